"""API conventions of every public function of ``mdjax_kernels.*``: arrays positional, options keyword-only.

In the spirit of dm_pix's ``api_test``: the modules are discovered from the
``kernels/`` folder, so a new module or function is checked without editing
this file. Three rules, each checked on every public function defined in its
module:

1. A static argument of a jitted function (``static_argnames`` /
   ``static_argnums``) is an option: it must be keyword-only.
2. A positional parameter annotated with a Python scalar or tuple type
   (``int``, ``float``, ``bool``, ``str``, ``tuple``), other than the first
   one (the subject of a host helper such as ``num_words(num_worlds)``), is
   an option: it must be keyword-only.
3. A positional parameter with a default must be an array: its docstring
   entry gives a dtype and shape (``f32[6]``, ``i32[]``, ...).
"""

from __future__ import annotations

import importlib
import inspect
import pathlib
import re

import pytest

KERNELS = pathlib.Path(__file__).resolve().parents[1] / "kernels"
SCALAR_TYPES = re.compile(r"^(int|float|bool|str|tuple(\[.*\])?)(\s*\|\s*None)?$")
ARRAY_DOC = r"(f32|f64|i32|i64|u32|bool|int32|float32)\["

# Known violations in modules other than this suite's owner's; each must be
# fixed at its source, after which the strict xfail fails and the entry goes.
KNOWN: dict = {}


def _public_functions():
    out = []
    for path in sorted(KERNELS.glob("*.py")):
        mod = importlib.import_module(f"mdjax_kernels.{path.stem}")
        for name, obj in sorted(vars(mod).items()):
            if name.startswith("_") or inspect.isclass(obj) or not callable(obj):
                continue
            fn = inspect.unwrap(obj)
            if getattr(fn, "__module__", None) != mod.__name__ or getattr(fn, "__name__", name) != name:
                continue  # imported from elsewhere, or an alias of another function
            out.append((path.stem, name, obj))
    return out


FUNCTIONS = _public_functions()


def _violations(obj):
    sig = inspect.signature(obj)
    params = list(sig.parameters.values())
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    bad = []
    info = getattr(obj, "_jit_info", None)
    if info is not None:
        static = set(info.static_argnames) | {params[i].name for i in info.static_argnums if i < len(params)}
        bad += [f"{p.name}: static argument passed positionally" for p in positional if p.name in static]
    for p in positional[1:]:
        ann = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", "")
        if p.annotation is not p.empty and SCALAR_TYPES.match(str(ann).strip()):
            bad.append(f"{p.name}: option ({ann}) passed positionally")
    doc = inspect.getdoc(obj) or ""
    for p in positional:
        if p.default is not p.empty and not re.search(rf"\b{p.name}: (optional )?{ARRAY_DOC}", doc):
            bad.append(f"{p.name}: positional with a default but not documented as an array")
    return bad


def test_discovers_the_kernel_modules():
    mods = {m for m, _, _ in FUNCTIONS}
    assert {"chamfer", "instances", "search", "occupancy", "bitset", "collision", "roadmap"} <= mods
    assert len(FUNCTIONS) > 40


def test_rules_catch_violations():
    # The checker itself on functions written here: each rule fires.
    import jax

    def opt_positional(x, size: int):
        """Args: x: f32[N]."""
        return x

    def default_positional(x, axis=-1):
        """Args: x: f32[N]."""
        return x

    def ok(x, region=None, *, size: int = 3):
        """Args: x: f32[N]. region: optional f32[6] box."""
        return x

    static = jax.jit(lambda x, k: x, static_argnames=("k",))
    assert _violations(opt_positional) == ["size: option (int) passed positionally"]
    assert _violations(default_positional) == ["axis: positional with a default but not documented as an array"]
    assert _violations(ok) == []
    assert _violations(static) == ["k: static argument passed positionally"]


@pytest.mark.parametrize("module,name,obj", FUNCTIONS, ids=[f"{m}.{n}" for m, n, _ in FUNCTIONS])
def test_options_after_the_arrays_are_keyword_only(module, name, obj, request):
    if (module, name) in KNOWN:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN[(module, name)]))
    assert _violations(obj) == []
