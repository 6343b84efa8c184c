"""review238: physical mode's single scattering with a medium's own Mitsuba phase function (``rayleigh``,
``tabphase``, ``blendphase``: ``phase.eval_pdf`` and ``phase.sample`` in the kernel) against its Henyey-Greenstein
formula (``hg``, the code path before), on the bundled scatter.xml rendered by raycast.

The scene at ``--res`` (default 96) with its hg (g = 0.3) and with each other phase function, a constant sky added
(so that the environment's directions are sampled too), each scene loaded once and rendered once to compile, then
the renders alternated (hg, rayleigh, tabphase, blendphase, hg, ...) ``--repeats`` times; per phase the median wall
time of ``mi.render`` and its ratio to hg's median.

    cd benchmarks && python review238_phase.py [--res 96] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time

from common import add_variant

PHASES = {
    "hg": '<phase type="hg"><float name="g" value="0.3"/></phase>',
    "rayleigh": '<phase type="rayleigh"/>',
    "tabphase": '<phase type="tabphase"><string name="values" value="0.2, 0.3, 0.6, 1.5, 4.0"/></phase>',
    "blendphase": ('<phase type="blendphase"><float name="weight" value="0.35"/><phase type="rayleigh"/>'
                   '<phase type="hg"><float name="g" value="0.7"/></phase></phase>'),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--repeats", type=int, default=7)
    add_variant(ap)
    args = ap.parse_args(argv)

    import rcq

    rcq.set_variant(args.variant)
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq.scenes
    from rcq.io.scene import load_scene

    text = open(rcq.scenes.path("scatter.xml"), encoding="utf-8").read()
    text = text.replace("data/absorb.vol", rcq.scenes.path("data/absorb.vol"))
    text = text.replace('<emitter type="directional">',
                        '<emitter type="constant"><rgb name="radiance" value="0.4, 0.5, 0.6"/></emitter>\n'
                        '    <emitter type="directional">')
    text = re.sub(r'<integrator type="\$integrator".*?</integrator>', '<integrator type="raycast"/>', text, flags=re.S)
    folder = tempfile.mkdtemp(prefix="rcq238_")
    scenes = {}
    for name, xml in PHASES.items():
        path = os.path.join(folder, f"{name}.xml")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(re.sub(r'<phase type="hg">.*?</phase>', xml, text, flags=re.S))
        scenes[name] = load_scene(path, res=str(args.res))
        dr.eval(mi.render(scenes[name], spp=4, seed=0))  # compiled
    times = {name: [] for name in PHASES}
    for r in range(args.repeats):
        for name, sc in scenes.items():
            t0 = time.perf_counter()
            img = mi.render(sc, spp=4, seed=r + 1)
            dr.eval(img)
            dr.sync_thread()
            times[name].append(time.perf_counter() - t0)
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(f"scatter.xml + sky, raycast, {args.res}^2, 4 spp, {args.repeats} alternated repeats, variant "
          f"{mi.variant()}, load {' '.join(load)}")
    base = float(np.median(times["hg"]))
    for name, t in times.items():
        med = float(np.median(t))
        print(f"{name:10s} median {1e3 * med:8.1f} ms  ratio to hg {med / base:.3f}  (min {1e3 * min(t):.1f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
