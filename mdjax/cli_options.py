"""The command line's shared vocabulary: one name, one meaning and one default per option across commands.

* ``--budgets`` — sample budgets K of ``eval gen`` (comma-separated); budgets above the number of sampled
  worlds N are clipped to N with a note (:func:`clip_budgets`). ``--K`` is a hidden alias.
* ``--neighbours`` — PRM roadmap neighbours per node of ``eval plan``. ``--k`` is a hidden alias.
* ``--voxel`` — the occupancy voxel edge of the collision model (``eval plan``, ``collide``), default
  :data:`VOXEL` (0.05 m). ``eval gen``'s instance-splitting voxel is ``--instance-voxel`` (0.10 m; ``--voxel``
  there is a hidden alias of it, kept for old scripts).
* ``--fuse-visible / --no-fuse-visible`` — fuse the worlds file's ``visible`` (observed) cloud into every
  sampled world before evaluating; on by default in every command (:data:`FUSE_VISIBLE`).
* Choices are enums, so typer checks them, lists them in ``--help`` and completes them in the shell
  (``mdjax --install-completion``). Their values are the library's own constants (a test checks that).

Nothing here imports jax: ``mdjax --help`` stays light.
"""

from __future__ import annotations

import enum

import typer


def _choices(name: str, values: tuple[str, ...]) -> type[enum.Enum]:
    return enum.Enum(name, {v: v for v in values}, type=str)


#: :data:`mdjax.generative.CHAMFER_MODES`
ChamferMode = _choices("ChamferMode", ("exact", "grid", "none"))
#: the exact-mode Chamfer distance forms of :class:`mdjax.generative.GenConfig`
ChamferForm = _choices("ChamferForm", ("diff", "dot"))
#: :data:`mdjax.bounds.METHODS`
IntervalMethod = _choices("IntervalMethod", ("hoeffding", "wilson", "clopper_pearson", "bernstein"))
#: :data:`mdjax.generative.D_TARGETS`
DTarget = _choices("DTarget", ("instance", "class"))
#: :data:`mdjax.generative.FAMILIES`
Family = _choices("Family", ("bonferroni", "none"))
#: :data:`mdjax.planning.ROADMAP_MODES`
RoadmapMode = _choices("RoadmapMode", ("shared", "per_prior"))
#: the graph searches of :class:`mdjax.planning.PlanConfig`
SearchMode = _choices("SearchMode", ("greedy", "exact"))
#: the collision methods of ``mdjax collide``
CollideMethod = _choices("CollideMethod", ("exact", "cspace"))

#: default occupancy voxel edge (m) of every command with ``--voxel``
VOXEL = 0.05
VOXEL_HELP = "Occupancy voxel edge (m) of the collision model."
#: default of ``--fuse-visible`` in every command
FUSE_VISIBLE = True
FUSE_VISIBLE_HELP = "Fuse the worlds file's 'visible' (observed) cloud into every sampled world."

PAPER_BUDGETS = "1,2,4,8,16,32,64,100"


def value(choice):
    """The plain string of an enum choice (or the string itself)."""
    return choice.value if isinstance(choice, enum.Enum) else choice


def aliased(primary, alias, *, default, flag: str, alias_flag: str):
    """The value of an option given as ``flag`` or its hidden alias ``alias_flag`` (not both)."""
    if alias is not None:
        if primary is not None and primary != alias:
            raise typer.BadParameter(f"{flag} and {alias_flag} are the same option; give one")
        return alias
    return default if primary is None else primary


def parse_list(text: str, cast, field: str) -> tuple:
    try:
        return tuple(cast(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise typer.BadParameter(f"{field}: expected a comma-separated list, got {text!r}") from None


def clip_budgets(ks, num_worlds: int, *, field: str = "--budgets") -> tuple[tuple[int, ...], str | None]:
    """Budgets clipped to ``num_worlds`` (N is added when some budget exceeded it), and the note saying so.

    Budgets must be positive integers (``ValueError`` naming ``field`` otherwise); order is kept, duplicates
    after clipping dropped.
    """
    ks = tuple(int(k) for k in ks)
    if not ks or any(k < 1 for k in ks):
        raise ValueError(f"{field}: expected positive sample budgets, got {list(ks)}")
    over = [k for k in ks if k > num_worlds]
    if not over:
        return ks, None
    out = []
    for k in ks:
        k = min(k, num_worlds)
        if k not in out:
            out.append(k)
    note = (f"note: {field} {','.join(map(str, over))} > N = {num_worlds} sampled worlds: clipped to "
            f"{','.join(map(str, out))}")
    return tuple(out), note


__all__ = ["ChamferForm", "ChamferMode", "CollideMethod", "DTarget", "FUSE_VISIBLE", "FUSE_VISIBLE_HELP", "Family",
           "IntervalMethod", "PAPER_BUDGETS", "RoadmapMode", "SearchMode", "VOXEL", "VOXEL_HELP", "aliased",
           "clip_budgets", "parse_list", "value"]
