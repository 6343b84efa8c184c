# ruff: noqa: E501 (the scenes' XML lines)
"""review291: rcq compare --quick's agreement verdict on correct scenes, fresh seeds each run, and on wrong ones.

Each run renders what ``rcq compare --quick`` renders for its verdict (volpath 6 x 64 spp, raycast 4 x 32 spp at
f = 16 without termination, the sample bound's floor) with its own seeds, and counts the FAILs with each test at
``alpha`` with Satterthwaite's plug-in degrees of freedom (before review291) and now (each at ``alpha / 4``,
rcq.analysis.stats.FAMILY_LEVEL; at most the dominant side's degrees of freedom, DOMINANT_DOF). The scenes (review282's,
written here with their grid): two absorbing spheres side by side, an absorbing sphere holding a smaller turned grid, an absorbing cube over a floor and a wall (volpath at max_depth=2: review291). Wrong raycasts that must still
FAIL: raycast's image 5 % darker where the medium is seen (the pixels below the sky's radiance), and a scattering
pair of spheres (albedo 0.8) under the sky with ``env_samples=0`` (the sky's single scattering left out).

    PYTHONPATH=. python benchmarks/review291_false_fail.py [--runs-per-scene 12] [--res 48] [--variant V]
"""

import argparse
import math
import os
import tempfile

import numpy as np
from common import add_variant

import rcq

SPHERES = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
    <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="48"/><rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="1.0, 0.8, 0.6"/></emitter>
  {sun}
  <shape type="sphere"><point name="center" value="-0.7, 0, 0"/><float name="radius" value="0.6"/><bsdf type="null"/>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="{albedo}"/><float name="scale" value="4.0"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/><boolean name="accel" value="false"/>
        <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/><scale value="0.6"/><translate value="-0.7, 0, 0"/></transform></volume></medium>
  </shape>
  <shape type="sphere"><point name="center" value="0.7, 0, 0"/><float name="radius" value="0.6"/><bsdf type="null"/>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="{albedo}"/><float name="scale" value="4.0"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/><boolean name="accel" value="false"/>
        <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/><scale value="0.6"/><translate value="0.7, 0, 0"/></transform></volume></medium>
  </shape>
</scene>"""

EDGE = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
    <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="48"/><rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="1.0, 0.8, 0.6"/></emitter>
  <shape type="sphere"><bsdf type="null"/>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="0.0"/><float name="scale" value="4.0"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/><boolean name="accel" value="false"/>
        <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/><rotate y="1" angle="30"/></transform></volume></medium>
  </shape>
</scene>"""

FLOORWALL = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
    <film type="hdrfilm"><integer name="width" value="48"/><integer name="height" value="48"/><rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="1.0, 0.8, 0.6"/></emitter>
  <shape type="rectangle"><transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/><translate y="-1.3"/></transform><bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf></shape>
  <shape type="rectangle"><transform name="to_world"><scale value="3"/><translate z="-1.5"/></transform><bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.5, 0.8"/></bsdf></shape>
  <emitter type="directional"><vector name="direction" value="-0.3, -1, -0.5"/><rgb name="irradiance" value="2, 2, 2"/></emitter>
  <shape type="cube"><bsdf type="null"/>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="0.0"/><float name="scale" value="4.0"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="blob.vol"/><boolean name="accel" value="false"/>
        <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform></volume></medium>
  </shape>
</scene>"""


def write_grid(path, n=32):
    import mitsuba as mi

    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    blob = np.exp(-((x - 0.2) ** 2 + (y + 0.1) ** 2 + z ** 2) / 0.3) \
        + 0.5 * np.exp(-((x + 0.5) ** 2 + (y - 0.4) ** 2 + (z - 0.3) ** 2) / 0.08)
    mi.VolumeGrid((blob / blob.max()).astype(np.float32)[..., None]).write(path)


def quick_stacks(path, res, seed_vp, seed_rc, max_depth, raycast=None):
    import mitsuba as mi

    from rcq.analysis.batches import render_batches
    from rcq.analysis.compare import analysis_grids, sample_bound_image
    from rcq.io.scene import load_scene_with

    scene = load_scene_with(path, {}, size=res)
    probe = mi.load_dict({"type": "raycast"})
    probe.renderer.options = probe.renderer.options.with_(samples_per_voxel=16.0, termination=0.0,
                                                          **(raycast or {}))
    floor = sample_bound_image(scene, analysis_grids(probe.renderer, scene)) / (6 * 64)
    vp = render_batches(scene, mi.load_dict({"type": "volpath", "max_depth": max_depth}), 6, 64, seed_vp)
    rc = render_batches(scene, probe, 4, 32, seed_rc)
    return rc, vp, floor


def verdicts(rc, vp, floor):
    from rcq.analysis import stats

    out = {}
    for now in (False, True):  # before review291 (both switches off) and now
        stats.FAMILY_LEVEL = stats.DOMINANT_DOF = now
        v, _ = stats.agreement(rc, vp, 0.01, floor=floor)
        out[now] = v
    return out


def interval(k, n):  # Clopper-Pearson 95 %
    from scipy.stats import beta

    lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
    hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
    return lo, hi


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs-per-scene", type=int, default=12)
    ap.add_argument("--res", type=int, default=48)
    add_variant(ap)
    args = ap.parse_args()
    rcq.set_variant(args.variant)
    import warnings

    warnings.simplefilter("ignore")
    tmp = tempfile.mkdtemp(prefix="review291-")
    write_grid(os.path.join(tmp, "blob.vol"))
    scenes = {"side": SPHERES.format(albedo="0.0", sun=""), "edge": EDGE, "floorwall": FLOORWALL,
              "side_scatter": SPHERES.format(albedo="0.8", sun="")}
    paths = {}
    for k, text in scenes.items():
        paths[k] = os.path.join(tmp, f"{k}.xml")
        with open(paths[k], "w") as fh:
            fh.write(text)
    fails = {False: 0, True: 0}
    n = 0
    for name in ("side", "edge", "floorwall"):
        depth = 2 if name == "floorwall" else -1
        for r in range(args.runs_per_scene):
            rc, vp, floor = quick_stacks(paths[name], args.res, 30_000 + 97 * r, 60_000 + 89 * r, depth)
            v = verdicts(rc, vp, floor)
            n += 1
            for fam in v:
                fails[fam] += not v[fam].passed
            print(f"{name} run {r}: min p {min(v[True].p_pixel, v[True].p_sumsq, v[True].p_region, v[True].p_mean):.3g}"
                  f" before {'FAIL' if not v[False].passed else 'PASS'}, now {'FAIL' if not v[True].passed else 'PASS'}",
                  flush=True)
    for fam, label in ((False, "before (each test at 0.01, plug-in dof)"), (True, "now (review291)")):
        lo, hi = interval(fails[fam], n)
        print(f"false FAILs, {label}: {fails[fam]} of {n} ({100 * fails[fam] / n:.1f} %; 95 % interval "
              f"{100 * lo:.1f} % to {100 * hi:.1f} %)")
    # wrong raycasts
    rc, vp, floor = quick_stacks(paths["side"], args.res, 31_000, 61_000, -1)
    dark = rc.copy()
    medium = rc.mean(axis=0).max(axis=-1) < 0.999 * rc.max()
    dark[:, medium] *= 0.95
    v = verdicts(dark, vp, floor)[True]
    print(f"raycast 5 % darker in the medium's {int(medium.sum())} pixels: {'PASS' if v.passed else 'FAIL'} ({v})")
    rc, vp, floor = quick_stacks(paths["side_scatter"], args.res, 32_000, 62_000, 2, raycast={"env_samples": 0})
    v = verdicts(rc, vp, floor)[True]
    print(f"scattering spheres, raycast env_samples=0: {'PASS' if v.passed else 'FAIL'} ({v})")
    print(math.nan if n == 0 else "done")


if __name__ == "__main__":
    main()
