"""review197: issue 19's error_target on scenes written the way users write them, against f = 64.

Writes the scenes (XML with .vol grids, an int16 CT-like NRRD, a uint16 MHD) into ``--dir`` and measures, for
targets of 4, 1 and 0.25 LSB (1/255 each) and samples_per_voxel=0.5, the largest error and the RMSE of each
error_target render against the f = 64 render of the same options, with the share of f = 64's samples it took;
also the uniform f = 0.5's largest error (that the check can fail). One JSON line per (scene, mode) into
``DIR/results.jsonl`` and a markdown table on stdout.

    cd benchmarks && python review197_user_scenes.py --dir /tmp/review197
    python review197_user_scenes.py --scenes sphere,mesh --modes post,pre,phong
"""

import argparse
import json
import os
import time
import warnings

import numpy as np
from common import add_variant

LSB = 1 / 255
MODES = {
    "post": {}, "pre": {"order": "pre"}, "jitter": {"jitter": True}, "phong": {"shading": "phong"},
    "bits8": {"accumulation_bits": 8}, "bits12": {"accumulation_bits": 12},
    "b2f": {"compositing": "back_to_front"}, "preint": {"order": "preintegrated"},
    "physical": {"tf": "none"}, "goss": {"order": "pre", "interpolation": "goss"},
}
GRID_SCENES = "sphere,cube,mesh,shells,fog,opaque,window,jump,integer"


def blobs(shape, k=4, seed=1, width=0.03):
    r = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in shape), indexing="ij")
    d = np.zeros(shape)
    for _ in range(k):
        c = r.uniform(0.25, 0.75, 3)
        d += r.uniform(0.4, 0.8) * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / width)
    return np.minimum(d, 1.0).astype(np.float32)


def shells(n=128, radii=(0.15, 0.5, 0.85)):
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    d = np.zeros_like(r)
    for rad in radii:  # thin shells, ~5 voxels, empty between
        d = np.maximum(d, np.clip(1 - np.abs(r - rad) / 0.04, 0, 1))
    return d.astype(np.float32)


def xml(D, name, shape_xml, integrator, extra="", vol="", grid_tw="", scale=1.0, fov=30):
    text = f"""<scene version="3.0.0">
    <default name="res" value="64"/>
    <integrator type="raycast">
{integrator}
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="{fov}"/>
        <transform name="to_world"><lookat origin="2.2, 1.3, 3.0" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="0.05, 0.06, 0.1"/></emitter>
    <emitter type="directional"><vector name="direction" value="-0.4, -1, -0.6"/>
        <rgb name="irradiance" value="1.0, 0.97, 0.9"/></emitter>
    {shape_xml.replace('MEDIUM', f'''<bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/> <float name="scale" value="{scale}"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="{vol}"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world">{grid_tw}</transform>
            </volume>
        </medium>''')}
{extra}
</scene>
"""
    with open(f"{D}/{name}.xml", "w") as fh:
        fh.write(text)


def tfpts(rows):
    return "; ".join(" ".join(f"{v:g}" for v in r) for r in rows)


SMOOTH = [[0, 0, 0, 0, 0], [0.15, 0.1, 0.2, 0.6, 0.0], [0.35, 0.2, 0.5, 0.9, 0.03], [0.6, 1.0, 0.6, 0.2, 0.2],
          [1.0, 1.0, 1.0, 0.9, 0.6]]
STEEP = [[0, 0, 0, 0, 0], [0.40, 0.1, 0.2, 0.9, 0.0], [0.43, 1.0, 0.6, 0.2, 0.4], [1.0, 1.0, 1.0, 1.0, 0.5]]
FOG = [[0, 0, 0, 0, 0], [0.2, 0.3, 0.5, 0.9, 0.0005], [1.0, 1.0, 0.8, 0.5, 0.003]]
OPAQUE = [[0, 0, 0, 0, 0], [0.1, 0.9, 0.5, 0.2, 0.0], [0.3, 0.2, 0.9, 0.4, 0.995], [1.0, 0.2, 0.9, 0.4, 0.995]]


def integ(tf_rows=None, tf=None):
    if tf_rows is not None:
        return (f'        <string name="tf" value="linear"/>\n'
                f'        <string name="tf_points" value="{tfpts(tf_rows)}"/>')
    return tf or ""

def write_scenes(D):
    import SimpleITK as sitk

    from rcq.io.volfile import write_vol

    os.makedirs(D + "/data", exist_ok=True)
    rng = np.random.default_rng(197)
    # A: a 40x32x24 grid ((Z, Y, X) = (24, 32, 40)), its own to_world (centred, scaled 1.7 x 1.1 x 0.8, turned
    # 33 degrees), inside a sphere
    write_vol(f"{D}/data/aniso.vol", blobs((24, 32, 40), k=7, seed=3, width=0.08))
    GRID_TW = ('<translate x="-0.5" y="-0.5" z="-0.5"/> <scale x="1.7" y="1.1" z="0.8"/> '
               '<rotate x="1" y="0.5" z="0.2" angle="33"/>')
    xml(D, "sphere", '<shape type="sphere"><float name="radius" value="0.6"/>'
        '<point name="center" x="0.05" y="0" z="0"/>MEDIUM</shape>', integ(SMOOTH), vol="data/aniso.vol",
        grid_tw=GRID_TW, fov=20)
    # B: the same grid in a turned cube (smaller than the grid's box in places, larger in others), steep TF
    xml(D, "cube", '<shape type="cube"><transform name="to_world"><scale value="0.55"/>'
        '<rotate x="0.3" y="1" z="-0.4" angle="51"/></transform>MEDIUM</shape>', integ(STEEP),
        vol="data/aniso.vol", grid_tw=GRID_TW, fov=20)
    # C: a mesh (an octahedron), not the grid's box
    verts = np.array([[0.7, 0, 0], [-0.7, 0, 0], [0, 0.6, 0], [0, -0.6, 0], [0, 0, 0.65], [0, 0, -0.65]]) \
        + [0.05, 0.02, 0]
    faces = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    with open(f"{D}/data/octa.obj", "w") as fh:
        fh.writelines(f"v {a:g} {b:g} {c:g}\n" for a, b, c in verts)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    xml(D, "mesh", '<shape type="obj"><string name="filename" value="data/octa.obj"/>MEDIUM</shape>', integ(SMOOTH),
        vol="data/aniso.vol", grid_tw=GRID_TW, fov=20)
    # E: shells in a cube
    CUBE = ('<shape type="cube"><transform name="to_world"><rotate x="0" y="1" z="0" angle="20"/></transform>'
            'MEDIUM</shape>')
    CUBE_TW = '<translate x="-0.5" y="-0.5" z="-0.5"/> <scale value="2"/> <rotate x="0" y="1" z="0" angle="20"/>'
    write_vol(f"{D}/data/shells.vol", shells())
    xml(D, "shells", CUBE, integ([[0, 0, 0, 0, 0], [0.05, 0.2, 0.4, 0.9, 0.0], [0.5, 0.9, 0.6, 0.3, 0.15],
                               [1.0, 1.0, 1.0, 1.0, 0.4]]), vol="data/shells.vol", grid_tw=CUBE_TW)
    # F: fog-thin medium
    blob48 = blobs((48, 48, 48), k=6, seed=5, width=0.06)
    write_vol(f"{D}/data/blob48.vol", blob48)
    xml(D, "fog", CUBE, integ(FOG), vol="data/blob48.vol", grid_tw=CUBE_TW)
    # G: near-opaque samples
    xml(D, "opaque", CUBE, integ(OPAQUE), vol="data/blob48.vol", grid_tw=CUBE_TW)
    # I: a TF with a jump: window TF
    xml(D, "window", CUBE, '        <string name="tf" value="window"/> <float name="tf_lo" value="0.3"/>'
        ' <float name="tf_hi" value="0.55"/> <rgb name="tf_color" value="0.9, 0.7, 0.4"/>'
        ' <float name="tf_alpha" value="0.3"/>', vol="data/blob48.vol", grid_tw=CUBE_TW)
    # I2: a linear TF with a near-jump (two points 1e-4 apart)
    xml(D, "jump", CUBE, integ([[0, 0, 0, 0, 0], [0.4, 0.1, 0.1, 0.5, 0.01], [0.4001, 1.0, 0.7, 0.3, 0.35],
                             [1.0, 1.0, 1.0, 1.0, 0.4]]), vol="data/blob48.vol", grid_tw=CUBE_TW)
    # H: integer data (0..1000, plateaus at exact TF control-point values), TF points at integers
    intd = np.round(blob48 * 1000.0)
    intd[20:28, 20:28, 20:28] = 300.0  # a plateau exactly at a control point
    intd[10:14, 30:36, 10:40] = 700.0
    write_vol(f"{D}/data/int.vol", intd.astype(np.float32))
    xml(D, "integer", CUBE, integ([[0, 0, 0, 0, 0], [100, 0.1, 0.2, 0.6, 0.0], [300, 0.9, 0.5, 0.2, 0.1],
                                [301, 0.9, 0.6, 0.3, 0.3], [700, 1.0, 0.9, 0.6, 0.5], [1000, 1, 1, 1, 0.6]]),
        vol="data/int.vol", grid_tw=CUBE_TW)
    # physical-mode scene: the anisotropic grid in the sphere, tf none
    xml(D, "physical", '<shape type="sphere"><float name="radius" value="0.6"/>MEDIUM</shape>', "",
        vol="data/aniso.vol", grid_tw=GRID_TW, scale=1.5, fov=20)

    # D: synthetic CT-like scan (air -1000, soft tissue ~40, bone ~1000), steep edges, NRRD with its own spacing/origin
    n = (40, 48, 44)  # (Z, Y, X)
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, k) for k in n), indexing="ij")
    ct = np.full(n, -1000.0)
    body = (x / 0.85) ** 2 + (y / 0.7) ** 2 + (z / 0.95) ** 2 < 1
    ct[body] = 40.0 + 10 * rng.standard_normal(body.sum())
    lung = ((x - 0.35) / 0.25) ** 2 + (y / 0.35) ** 2 + (z / 0.5) ** 2 < 1
    ct[lung] = -800.0
    bone = ((x + 0.2) ** 2 + (y + 0.1) ** 2 < 0.12 ** 2) & (np.abs(z) < 0.8)
    ct[bone] = 1100.0
    rib = (np.abs(np.sqrt((x / 0.85) ** 2 + (y / 0.7) ** 2) - 0.85) < 0.06) & (np.abs(z % 0.4 - 0.2) < 0.05)
    ct[rib] = 700.0
    ct = ct.astype(np.int16)
    img = sitk.GetImageFromArray(ct)
    img.SetSpacing((0.9, 1.1, 2.5))
    img.SetOrigin((-120.0, 35.0, 410.0))
    sitk.WriteImage(img, f"{D}/ct.nrrd")
    # MHD of the integer scene's data (uint16), other spacing and origin
    img2 = sitk.GetImageFromArray(intd.astype(np.uint16))
    img2.SetSpacing((0.5, 0.5, 0.8))
    img2.SetOrigin((10.0, -5.0, 3.0))
    sitk.WriteImage(img2, f"{D}/int.mhd")


def _load(D, name):
    from rcq.io.scene import load_scene

    if name.endswith((".nrrd", ".mhd")):
        from rcq.scan.render import centred, prepare
        from rcq.scan.scene import load_scene as scan_load

        prep = prepare(f"{D}/{name}", preset="ct-bone" if "ct" in name else "auto", res=64)
        return scan_load(centred(prep.scan), prep.tf, prep.settings)
    return load_scene(f"{D}/{name}.xml")


def _shot(scene, opts, seed=1):
    import drjit as dr

    from rcq.io.scene import render

    r = scene.integrator().renderer
    r.set_options(**opts)
    r.count_samples = True
    t = time.perf_counter()
    img = np.array(render(scene, seed=seed), np.float64)
    return img, float(dr.sum(r.last_steps)[0]), time.perf_counter() - t


def measure(D, name, mode, targets=(4.0, 1.0, 0.25)):
    scene = _load(D, name)  # (afresh: set_options keeps what an earlier mode set)
    base = dict(MODES[mode])
    if name.endswith((".nrrd", ".mhd")) and "shading" not in base:
        base["shading"] = "none"  # (the preset's shading off, but for the phong mode)
    rec = {"scene": name, "mode": mode}
    try:
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            ref, nref, _ = _shot(scene, dict(base, samples_per_voxel=64.0, error_target=0.0))
            coarse, _, _ = _shot(scene, dict(base, samples_per_voxel=0.5, error_target=0.0))
            rec["coarse_max"] = float(np.abs(coarse - ref)[..., :3].max() / LSB)
            for tg in targets:
                img, n, t = _shot(scene, dict(base, samples_per_voxel=0.5, error_target=tg * LSB))
                e = np.abs(img - ref)[..., :3]
                rec[f"t{tg}"] = {"max": float(np.nanmax(e) / LSB), "rmse": float(np.sqrt(np.nanmean(e ** 2)) / LSB),
                                 "nan": int(np.isnan(img).sum()), "samples": n / nref if nref else None,
                                 "met": bool(np.nanmax(e) <= tg * LSB) and not np.isnan(img).any()}
            rec["warnings"] = sorted({str(x.message)[:200] for x in w})
    except Exception as exc:  # noqa: BLE001 (a refusal is a result: physical mode takes no pre order)
        rec["error"] = f"{type(exc).__name__}: {exc}"[:400]
    return rec


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default="/tmp/review197")
    ap.add_argument("--scenes", default=GRID_SCENES + ",physical,ct.nrrd,int.mhd")
    ap.add_argument("--modes", default=",".join(MODES))
    add_variant(ap)
    args = ap.parse_args()
    import mitsuba as mi

    mi.set_variant(args.variant)
    write_scenes(args.dir)
    print("| scene | mode | f = 0.5: max | 4 LSB: max / RMSE, samples | 1 LSB | 0.25 LSB |")
    print("|---|---|---|---|---|---|")
    with open(f"{args.dir}/results.jsonl", "a") as out:
        for name in args.scenes.split(","):
            for mode in args.modes.split(","):
                rec = measure(args.dir, name, mode)
                out.write(json.dumps(rec) + "\n")
                if "error" in rec:
                    print(f"| {name} | {mode} | refused: {rec['error'][:80]} | | | |", flush=True)
                    continue
                cells = [f"{rec[k]['max']:.4f} / {rec[k]['rmse']:.5f}, {rec[k]['samples']:.2f}"
                         + ("" if rec[k]["met"] else " **missed**") for k in ("t4.0", "t1.0", "t0.25")]
                print(f"| {name} | {mode} | {rec['coarse_max']:.2f} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
