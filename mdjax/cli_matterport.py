"""``mdjax matterport tasks`` and ``mdjax matterport info``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer


def tasks(
    house: Path = typer.Option(..., "--house", help="A Matterport3D house_segmentations/<id>.house file."),
    ply: Optional[Path] = typer.Option(None, "--ply", help="Directory with region<k>.ply meshes "
                                                          "(region_segmentations); no GT clouds without it."),
    out: Path = typer.Option(..., "--out", help="Tasks .jsonl to write (GT clouds go to gt/ beside it)."),
    worlds: Optional[Path] = typer.Option(None, "--worlds", help="Also write the GT (oracle) worlds .npz here."),
    mapping: Optional[Path] = typer.Option(None, "--mapping", help="category_mapping.tsv to read instead of the "
                                                                  "shipped table."),
    points: int = typer.Option(50_000, "--points", help="GT cloud points per region."),
    seed: int = typer.Option(0, "--seed", help="Sampling seed."),
    start_distance: float = typer.Option(1.0, help="Robot start distance outside the region's door (m)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
):
    """Writes core-format tasks (one per target-class object instance in a room of the five types)."""
    import numpy as np

    from mdjax.matterport import build_tasks, label_agreement, load_category_mapping, object_id_agreement, read_house
    from mdjax.matterport.dataset import read_region_meshes, write_tasks_and_clouds

    try:
        h = read_house(house)
        meshes = read_region_meshes(ply, h, progress=progress) if ply is not None else {}
        table = load_category_mapping(mapping).labels() if mapping is not None else None
        tk, clouds = build_tasks(h, meshes, points_per_region=points, seed=seed, mapping=table,
                                 start_distance=start_distance, house_id=house.stem)
        info = write_tasks_and_clouds(out, tk, clouds, worlds=None if worlds is None else str(worlds))
        if meshes:  # which per-face category convention the meshes follow (1.0 = agrees with the objects)
            agree = [label_agreement(m, h, mapping=table) for m in meshes.values()]
            vals = {k: [a[k] for a in agree if not np.isnan(a[k])] for k in agree[0]}
            info["label_agreement"] = {k: float(np.mean(v)) if v else None for k, v in vals.items()}
            ids = {str(k): object_id_agreement(m, h, region=k) for k, m in meshes.items()}
            info["segment_ids"] = {"conventions": sorted({d["convention"] for d in ids.values()}),
                                   "per_region": ids}
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    typer.echo(json.dumps(info))


def info(house: Path = typer.Option(..., "--house", help="A Matterport3D .house file.")):
    """Prints the record counts and the rooms of a .house file as JSON."""
    from mdjax.matterport import read_house

    try:
        h = read_house(house)
    except ValueError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2)
    counts = {k: len(getattr(h, k)) for k in ("levels", "regions", "portals", "surfaces", "vertices", "panoramas",
                                              "images", "categories", "objects", "segments")}
    rooms = {}
    for r in h.regions:
        if r.room_type:
            rooms[r.room_type] = rooms.get(r.room_type, 0) + 1
    typer.echo(json.dumps({"name": h.name, "counts": counts, "rooms": rooms}))


def register(app: typer.Typer, eval_app: typer.Typer) -> None:
    """Adds the ``matterport`` command group to the ``mdjax`` app."""
    mpt = typer.Typer(add_completion=False, no_args_is_help=True, help="Matterport3D loaders (needs the dataset).")
    mpt.command("tasks")(tasks)
    mpt.command("info")(info)
    app.add_typer(mpt, name="matterport")
