"""Resident memory a grid adds at load and at the first render, per order, against rcq's estimates (review74).

Each (N, order, data format) runs in a fresh process on an N^3 float32 ``.vol`` file in a scene XML (the
path ``rcq render scene.xml`` takes: Mitsuba reads the file, rcq reads Mitsuba's grid in place). Reported,
in bytes per voxel:
``mitsuba`` = RSS after loading the scene - RSS before (Mitsuba's grid, with what loading it left),
``rcq`` = the peak (VmHWM) after rcq's set-up and one 64^2 frame - RSS after loading (what rcq adds), and ``total`` =
the peak - RSS before, against :data:`rcq.io.volfile.BYTES_PER_VOXEL` (the check before loading) and
:data:`rcq.volume.grid.GRID_BYTES` (+ ``PRE_BYTES`` per padded voxel in order pre: the check after it).
Two sizes separate the bytes per voxel (the slope) from what does not grow with the grid (compiling, the
film: the intercept).

    cd benchmarks && python memory_estimates.py [--n 256 384] [--json results-memory-estimates.json]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

from common import BENCH_TF, add_variant, save_rows, sphere_density

ORDERS = ("post", "pre", "preintegrated")

CHILD = r"""
import os, sys
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
def hwm():  # this process's own peak: ru_maxrss keeps the parent's across fork and exec (Linux)
    return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmHWM:"))
import rcq, drjit as dr, mitsuba as mi
rcq.set_variant({variant!r})
from rcq.io.scene import load_scene, render
base = rss()
scene = load_scene({xml!r})
dr.sync_thread()
loaded, load_peak = rss(), hwm()
img = render(scene, spp=1)
peak = hwm()
print(base, loaded, load_peak, peak)
"""

XML = """<scene version="3.0.0">
    <integrator type="raycast"><string name="tf" value="linear"/><string name="tf_points" value="{tf}"/>
        <string name="order" value="{order}"/><float name="samples_per_voxel" value="1"/>
        <string name="data_format" value="{fmt}"/></integrator>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="2.5, 1.8, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="64"/></film>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler></sensor>
    <shape type="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="{vol}"/>
                <transform name="to_world"><scale value="2"/><translate value="-0.5, -0.5, -0.5"/></transform>
            </volume></medium></shape>
</scene>
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[256, 384])
    ap.add_argument("--orders", nargs="+", default=list(ORDERS))
    ap.add_argument("--formats", nargs="+", default=["float32"])
    ap.add_argument("--json", default="results-memory-estimates.json")
    add_variant(ap)
    args = ap.parse_args(argv)
    from rcq.io.volfile import write_vol

    here = os.path.dirname(os.path.abspath(__file__))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.n:
            vol = os.path.join(tmp, f"g{n}.vol")
            write_vol(vol, sphere_density(n))
            for order, fmt in ((o, f) for o in args.orders for f in args.formats):
                xml = os.path.join(tmp, f"g{n}-{order}-{fmt}.xml")
                with open(xml, "w", encoding="utf-8") as fh:
                    fh.write(XML.format(tf=BENCH_TF, order=order, vol=vol, fmt=fmt))
                code = CHILD.format(variant=args.variant, xml=xml)
                out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800,
                                     cwd=here)
                if out.returncode != 0:
                    print(n, order, "FAILED", out.stderr[-800:], flush=True)
                    continue
                base, loaded, load_peak, peak = (int(v) for v in out.stdout.split()[-4:])
                v = n ** 3
                row = {"n": n, "order": order, "data_format": fmt, "mitsuba_bpv": (loaded - base) / v,
                       "load_peak_bpv": (load_peak - base) / v, "rcq_bpv": (peak - loaded) / v,
                       "total_bpv": (peak - base) / v, "base_mib": base / 2**20, "peak_mib": peak / 2**20}
                rows.append(row)
                print(f"{n}^3 {order:14s} {fmt}: Mitsuba {row['mitsuba_bpv']:.2f} B/voxel (load peak "
                      f"{row['load_peak_bpv']:.2f}), rcq adds {row['rcq_bpv']:.2f}, total {row['total_bpv']:.2f} "
                      f"(peak {peak / 2**20:.0f} MiB over {base / 2**20:.0f} MiB before)", flush=True)
            os.remove(vol)
    for order, fmt in ((o, f) for o in args.orders for f in args.formats):  # slope and intercept of two sizes
        pts = sorted(((r["n"] ** 3, r) for r in rows if (r["order"], r["data_format"]) == (order, fmt)),
                     key=lambda p: p[0])
        if len(pts) >= 2:
            (v0, a), (v1, b) = pts[0], pts[-1]
            for what in ("rcq", "total"):
                y0, y1 = a[f"{what}_bpv"] * v0, b[f"{what}_bpv"] * v1
                slope = (y1 - y0) / (v1 - v0)
                rest = (y0 - slope * v0) / 2**20
                print(f"{order:14s} {fmt} {what}: {slope:.2f} B/voxel + {rest:.0f} MiB", flush=True)
    save_rows(args.json, args, rows, n=args.n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
