"""The light core: the CLI and the Python API run without the perception stack.

``mdjax --help``, ``eval gen``, ``eval plan``, ``collide`` and ``import mdjax``
must not import torch, open3d, transformers, diffusers or OpenCV (those are the
``perception`` extra). Each check runs in a fresh interpreter (this test
process may already hold torch from other tests) and reads ``sys.modules``
after real commands on small inputs; a second run makes those packages
unimportable, as on a machine without them (open3d's libusb missing).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import planner_worlds as pw
from mdjax.io import save_worlds

HEAVY = ("torch", "open3d", "transformers", "diffusers", "cv2")

SCRIPT = textwrap.dedent("""
    import json, sys

    BLOCK = set(json.loads(sys.argv[1]))

    class Missing:
        # A meta-path finder that answers like an uninstalled package (ModuleNotFoundError with .name).
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCK:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Missing())
    import mdjax  # noqa: F401
    after_import = sorted(m for m in sys.modules if m.split(".")[0] in HEAVY)
    from mdjax.cli import app
    codes = {}
    for argv in json.loads(sys.argv[2]):
        try:
            app(argv, standalone_mode=False)
            codes[" ".join(argv)] = 0
        except SystemExit as e:
            codes[" ".join(argv)] = e.code
    heavy = sorted({m.split(".")[0] for m in sys.modules if m.split(".")[0] in HEAVY})
    print(json.dumps({"after_import": after_import, "heavy": heavy, "codes": codes}))
""")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("light")
    from mdjax.example import write_example

    write_example(d / "ex", num_tasks=1, num_worlds=3, density=15.0)
    gt = pw.room(70, num_points=2000, num_boxes=3)
    box = gt[gt[:, 3] == 7][:, :3]
    task = {"task_id": "t0", "room": "bedroom", "object": "shelf",
            "gt_boxes": [np.r_[box.min(0), box.max(0)].tolist()],
            "search_volume": {"polygon": [[0.2, 0.2], [4.8, 0.2], [4.8, 4.8], [0.2, 4.8]], "z": [0.0, 2.0]},
            "start": [0.6, 0.6, 0.3]}
    (d / "tasks.jsonl").write_text(json.dumps(task) + "\n")
    save_worlds(d / "worlds.npz", pw.worlds(5, 4, num_points=2000, num_boxes=3)[None], task_ids=["t0"])
    save_worlds(d / "gt.npz", gt[None, None], task_ids=["t0"])
    np.save(d / "c.npy", np.array([[1.0, 1.0, 0.0]], np.float32))
    ex = d / "ex"
    return [
        ["--help"],
        ["eval", "gen", "--tasks", str(ex / "tasks.jsonl"), "--worlds", str(ex / "worlds.npz"), "--K", "1,2",
         "--out", str(d / "gen.json"), "--no-progress", "--chamfer", "grid"],
        ["eval", "plan", "--tasks", str(d / "tasks.jsonl"), "--worlds", str(d / "worlds.npz"), "--gt",
         str(d / "gt.npz"), "--out", str(d / "plan.json"), "--num-nodes", "60", "--neighbours", "6",
         "--resamples", "50",
         "--no-progress"],
        ["collide", "--worlds", str(d / "worlds.npz"), "--configs", str(d / "c.npy"), "--out", str(d / "o.npy")],
    ], d


def _run(block, argvs):
    code = f"HEAVY = {HEAVY!r}\n" + SCRIPT
    res = subprocess.run([sys.executable, "-c", code, json.dumps(list(block)), json.dumps(argvs)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_core_commands_import_no_perception_stack(inputs):
    argvs, d = inputs
    r = _run((), argvs)
    assert r["after_import"] == []
    assert r["heavy"] == [], f"the light core imported {r['heavy']}"
    assert all(c == 0 for c in r["codes"].values()), r["codes"]
    # the commands really ran: their outputs exist and hold results
    assert json.loads((d / "gen.json").read_text())["K"] == [1, 2]
    plan = json.loads((d / "plan.json").read_text())
    assert [t["task_id"] for t in plan["tasks"]] == ["t0"]
    # eval plan's JSON carries its provenance: the settings as given and the digests of its three inputs
    assert plan["provenance"]["settings"]["num_nodes"] == 60 and plan["provenance"]["settings"]["neighbours"] == 6
    assert set(plan["provenance"]["inputs"]) == {"tasks", "worlds", "gt"}
    assert np.load(d / "o.npy").shape == (1, 4)


def test_help_and_gen_work_with_the_perception_stack_missing(inputs):
    argvs, d = inputs
    r = _run(HEAVY, [argvs[0], argvs[1], argvs[3]])
    assert r["heavy"] == []
    assert all(c == 0 for c in r["codes"].values()), r["codes"]


def test_the_blocker_really_blocks():
    """The fake-missing finder makes a perception import fail (so the test above can fail)."""
    code = f"HEAVY = {HEAVY!r}\n" + SCRIPT.replace("import mdjax  # noqa: F401", "import perception.align")
    res = subprocess.run([sys.executable, "-c", code, json.dumps(["torch"]), "[]"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode != 0 and "No module named 'torch'" in res.stderr
