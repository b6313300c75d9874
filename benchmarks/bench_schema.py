"""Validation time and error wording of one 10-key run table: neckjax.core.schema against
jsonschema and pydantic (each skipped when not installed). Run: python benchmarks/bench_schema.py
(2026-12-17, shared 2-CPU machine: schema 35 µs, jsonschema 485 µs, pydantic 22 µs per table)."""

import time

from neckjax.core import schema as S


table = {"model": "1dof", "law": "camacho", "limits": "smooth", "gravity": False, "muscles": "none",
         "solver": "rodas5p", "rtol": 1e-5, "atol": 1e-7, "dt0": 1e-5, "max_steps": 16384}
bad = dict(table, rtol=-1e-7)
specs = {"model": S.Spec("choice", "", "1dof", choices=("1dof", "2dof")),
         "law": S.Spec("choice", "", "camacho", choices=("camacho", "thesis")),
         "limits": S.Spec("choice", "", "smooth", choices=("smooth", "stop", "none")),
         "gravity": S.Spec("bool", "", False), "muscles": S.Spec("choice", "", "none", choices=("none", "reflex")),
         "solver": S.Spec("choice", "", "rodas5p", choices=("rodas5p", "rodas4", "kvaerno5")),
         "rtol": S.Spec("float", "-", 1e-6, lo=0, lo_open=True, hi=0.1), "atol": S.Spec("float", "rad, rad/s", 1e-8, lo=0, lo_open=True),
         "dt0": S.Spec("float", "s", 1e-5, lo=0, lo_open=True), "max_steps": S.Spec("int", "steps", 16384, lo=1)}
N = 10000
def timeit(f):
    t = time.perf_counter()
    for _ in range(N): f()
    return (time.perf_counter() - t) / N * 1e6
print("own schema: %.1f us" % timeit(lambda: S.parse("f.toml", "model", table, specs)))
try: S.parse("f.toml", "model", bad, specs)
except ValueError as e: print("   error:", e)
try:
    import jsonschema
except ImportError:
    jsonschema = None
js = {"type": "object", "additionalProperties": False, "properties": {
  "model": {"enum": ["1dof", "2dof"]}, "law": {"enum": ["camacho", "thesis"]}, "limits": {"enum": ["smooth", "stop", "none"]},
  "gravity": {"type": "boolean"}, "muscles": {"enum": ["none", "reflex"]}, "solver": {"enum": ["rodas5p", "rodas4", "kvaerno5"]},
  "rtol": {"type": "number", "exclusiveMinimum": 0, "maximum": 0.1}, "atol": {"type": "number", "exclusiveMinimum": 0},
  "dt0": {"type": "number", "exclusiveMinimum": 0}, "max_steps": {"type": "integer", "minimum": 1}}}
if jsonschema is not None:
    V = jsonschema.Draft202012Validator(js)
    print("jsonschema: %.1f us" % timeit(lambda: V.validate(table)))
    try: V.validate(bad)
    except jsonschema.ValidationError as e: print("   error:", e.message, "| path:", list(e.path))
try:
    import pydantic
except ImportError:
    raise SystemExit("pydantic not installed: skipped")
from typing import Literal
class M(pydantic.BaseModel, frozen=True, extra="forbid", strict=True):
    model: Literal["1dof", "2dof"] = "1dof"; law: Literal["camacho", "thesis"] = "camacho"
    limits: Literal["smooth", "stop", "none"] = "smooth"; gravity: bool = False
    muscles: Literal["none", "reflex"] = "none"; solver: Literal["rodas5p", "rodas4", "kvaerno5"] = "rodas5p"
    rtol: float = pydantic.Field(1e-6, gt=0, le=0.1); atol: float = pydantic.Field(1e-8, gt=0)
    dt0: float = pydantic.Field(1e-5, gt=0); max_steps: int = pydantic.Field(16384, ge=1)
print("pydantic %s: %.1f us" % (pydantic.VERSION, timeit(lambda: M(**table))))
try: M(**bad)
except pydantic.ValidationError as e: print("   error:", str(e).replace("\n", " | "))
