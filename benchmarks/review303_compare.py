"""review303: ``rcq compare --quick`` (raycast against volpath, its statistical test) with ``hide_emitters=true``
on scenes with an area lamp and fog: a lamp inside a ball of fog (homogeneous, and a heterogeneous blob), a lamp
behind the ball, a sphere lamp whose medium is its own interior; each with
:data:`rcq.march.surfaces.LAMPS_IN_MEDIA_STOP` on (the fix) and off (review296's code: every hidden lamp passed).
The dim cases: a lamp of radiance 1e-5 with a diffuse face (reflectance 0.5) facing up, to the light, so that
compare's statistical test keeps its power (at radiance 3 its sample bound near the lamp leaves it none).
Prints each run's verdict, max |t| and wall time.

    PYTHONPATH=. python benchmarks/review303_compare.py [res] [case ...]
"""
import sys
import tempfile
import time
from pathlib import Path

import rcq

rcq.set_variant()

from rcq.analysis import compare  # noqa: E402
from rcq.march import surfaces  # noqa: E402
from tests import test_review283 as t  # noqa: E402

LAMP = ('<shape type="rectangle" id="lamp"><transform name="to_world"><scale value="0.4"/>'
        '<translate x="{x}" y="{y}" z="{z}"/></transform>'
        '<emitter type="area"><rgb name="radiance" value="3"/></emitter></shape>')
# (a dim lamp with a lit face: compare's sample bound takes an area light's emitter sample at 0.01 from a lamp inside
# the medium's box, 2 L A p / 1e-4, which at radiance 3 left every test powerless: "could hardly have failed")
DIM = ('<shape type="rectangle" id="lamp"><transform name="to_world"><scale value="0.5"/>'
       '<rotate x="1" angle="-90"/></transform><bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>'
       '<emitter type="area"><rgb name="radiance" value="1e-5"/></emitter></shape>')
BALL = '<shape type="sphere" id="ball"><bsdf type="null"/><ref id="fog" name="interior"/></shape>'
SPHERE_LAMP = ('<shape type="sphere" id="lamp"><float name="radius" value="0.6"/><bsdf type="null"/>'
               '<ref id="fog" name="interior"/><emitter type="area"><rgb name="radiance" value="3"/></emitter></shape>')
CASES = {"inside": ("homogeneous", BALL + LAMP.format(x=0, y=0, z=0)),
         "inside_grid": ("heterogeneous", BALL + LAMP.format(x=0, y=0, z=0)),
         "inside_dim": ("homogeneous", BALL + DIM),
         "inside_grid_dim": ("heterogeneous", BALL + DIM),
         "behind": ("homogeneous", BALL + LAMP.format(x=-0.3, y=-0.5, z=-1.8)),
         "sphere": ("homogeneous", SPHERE_LAMP)}


def scene_xml(folder: Path, case: str) -> str:
    kind, shapes = CASES[case]
    x = t._XML.replace('<integrator type="raycast"/>',
                       '<integrator type="raycast"><boolean name="hide_emitters" value="true"/></integrator>')
    p = folder / f"{case}.xml"
    p.write_text(x.format(media=t._medium_xml(folder, "fog", kind), shapes=shapes, light=t._LIGHTS["point"]))
    return str(p)


def run(path: str, out: str, res: int, stop: bool) -> dict:
    surfaces.LAMPS_IN_MEDIA_STOP = stop
    t0 = time.perf_counter()
    try:
        a = compare.run_compare(path, out, res=res, quick=True, progress=lambda s: None)["agreement"]
        verdict = f"{'PASS' if a['passed'] else 'FAIL'} max |t| {a['max_abs_t']:.2f}"
    except Exception as e:  # (the sphere lamp: raycast refuses the medium's emitter shape)
        verdict = f"{type(e).__name__}: {str(e)[:90]}"
    return {"verdict": verdict, "s": time.perf_counter() - t0}


def main():
    res = int(sys.argv[1]) if len(sys.argv) > 1 else 16
    cases = sys.argv[2:] or list(CASES)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for case in cases:
            path = scene_xml(d, case)
            for stop in (False, True):
                r = run(path, str(d / f"{case}_{stop}"), res, stop)
                print(f"{case:12s} {'fix   ' if stop else 'before'} {r['verdict']}  {r['s']:.1f} s", flush=True)


if __name__ == "__main__":
    main()
