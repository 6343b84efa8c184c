"""The ``rcq`` command line: ``rcq render|sweep|compare|precision|bits|study|scenes ...``.

Exit status: 0 on success, 2 on an error, 1 when ``compare`` finds
raycast and volpath disagree.

The only module that parses command lines. Errors are printed as one line
``rcq: error: ...`` and give exit status 2; a missing or unusable libLLVM
says what to install.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _defines(pairs) -> dict:
    out = {}
    for item in pairs or []:
        if "=" not in item:
            raise SystemExit(f"rcq: error: -D expects name=value (got {item!r})")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _friendly(exc: BaseException) -> str:
    """The most useful line of an error, digging into Mitsuba's wrapped ones."""
    from rcq.errors import RcqError

    seen, visited = exc, set()
    while seen is not None and id(seen) not in visited:  # chains can loop
        if isinstance(seen, RcqError):
            return str(seen)
        visited.add(id(seen))
        seen = seen.__cause__ or seen.__context__
    text = str(exc)
    for marker in ("OptionError: ", "SceneError: ", "BackendError: ", "RcqError: "):
        if marker in text:
            return text.rsplit(marker, 1)[1].strip().splitlines()[0]
    return text.strip().splitlines()[-1] if text.strip() else type(exc).__name__


def _scene_file(arg: str) -> str:
    """A scene argument as a file: an existing path as given, else a bundled scene's name
    (``demo`` or ``demo.xml``, see :mod:`rcq.scenes`), its data generated on first use."""
    if os.path.exists(arg) or os.sep in arg or "/" in arg:
        return arg
    import rcq.scenes

    if arg in rcq.scenes.names() or f"{arg}.xml" in rcq.scenes.names():
        return rcq.scenes.path(arg)
    from rcq.errors import SceneError

    bundled = ", ".join(n[:-4] for n in rcq.scenes.names())
    raise SceneError(f"scene file {arg!r} does not exist, and no bundled scene has that name ({bundled})")


def cmd_render(args) -> int:
    import rcq
    from rcq.io import images as io
    from rcq.io.scene import load_scene, render

    rcq.set_variant(args.variant)
    scene = load_scene(_scene_file(args.scene), **_defines(args.define))
    t0 = time.perf_counter()
    img = render(scene, spp=args.spp)
    seconds = time.perf_counter() - t0
    out = args.output
    if not out.lower().endswith(".exr"):
        raise SystemExit(f"rcq: error: -o must name an .exr file (got {out!r})")
    io.write_exr(out, img)
    png = os.path.splitext(out)[0] + ".png"
    io.write_png(png, img)
    h, w = img.shape[:2]
    print(f"rendered {args.scene} at {w}x{h} in {seconds:.3f} s -> {out}, {png}")
    return 0


def cmd_sweep(args) -> int:
    import rcq
    from rcq.analysis.sweep import parse_param, run_sweep

    rcq.set_variant(args.variant)
    params = [parse_param(p) for p in args.param or []]
    result = run_sweep(_scene_file(args.scene), params, args.output, defines=_defines(args.define), spp=args.spp,
                       reference=_defines(args.reference) or None, progress=lambda line: print(line, flush=True))
    print(f"{len(result.records)} renders -> {args.output}/results.json, results.csv, contact_sheet.png")
    return 0


def _typed(value: str):
    low = value.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(value)
    except ValueError:
        return value


def cmd_compare(args) -> int:
    import rcq
    from rcq.analysis.compare import format_table, run_compare

    rcq.set_variant(args.variant)
    opts = {k: _typed(v) for k, v in _defines(args.raycast).items()}
    res = run_compare(_scene_file(args.scene), args.output, res=args.res, quick=args.quick,
                      defines=_defines(args.define), raycast_options=opts,
                      progress=lambda line: print(line, flush=True))
    print(format_table(res))
    verdict = res["agreement"]
    print(f"{'PASS' if verdict['passed'] else 'FAIL'}: raycast and volpath "
          f"{'agree' if verdict['passed'] else 'disagree'} (see {args.output}/t_image.png)")
    return 0 if verdict["passed"] else 1


def cmd_study(args) -> int:
    import rcq
    from rcq.analysis.study import run_study

    rcq.set_variant(args.variant)
    res = run_study(args.output, quick=args.quick, fresh=args.fresh, progress=lambda line: print(line, flush=True))
    bad = [c for c in res["claims"] if c["agree"] == "no"]
    print(f"{len(res['claims'])} claims, {len(bad)} not reproduced; {res['seconds']:.0f} s -> "
          f"{args.output}/index.html, results.json")
    return 0


def cmd_precision(args) -> int:
    import json

    import rcq
    from rcq.analysis.precision_study import run_precision

    rcq.set_variant(args.variant)
    res = run_precision(_scene_file(args.scene), args.output, quick=args.quick, f=args.samples_per_voxel,
                        progress=lambda line: print(line, flush=True))
    print(json.dumps(res["fig10"]["max_within_1_lsb_from_bits"]), "-> first buffer bits with max error <= 1 LSB")
    print(f"wrote {args.output}/precision.json and its figures")
    return 0


def cmd_bits(args) -> int:
    from rcq.optics import precision as pr

    eps, f = args.epsilon, args.samples_per_voxel
    pr.check(eps, f)
    print(f"epsilon = {eps:g}, f = {f:g} samples per voxel")
    a_small = pr.corrected_opacity(eps, f)
    t_big = pr.transmittance_of_near_opaque(eps, f)
    for rounding in ("truncate", "nearest"):
        sup = pr.bits_supersampling(eps, f, rounding)
        sub = pr.bits_subsampling(eps, f, rounding)
        print(f"  {rounding:8s}: opacity {eps:g} -> alpha' = {a_small:.6g} stays nonzero with {sup} bits; "
              f"opacity 1 - {eps:g} -> alpha' = 1 - {t_big:.6g} stays below 1 with {sub} bits")
    kind = "supersampling" if f > 1 else "subsampling" if f < 1 else "no resampling"
    need = pr.bits_supersampling(eps, f) if f >= 1 else pr.bits_subsampling(eps, f)
    print(f"{kind}: the report's rule (truncation) needs {need} bits")
    return 0


def cmd_scenes(args) -> int:
    import rcq.scenes

    folder = rcq.scenes.materialise(args.output)
    print(f"scenes in {folder}: {', '.join(n[:-4] for n in rcq.scenes.names())} "
          f"(render one by name, e.g. rcq render demo -o out/demo.exr, or as {os.path.join(folder, 'demo.xml')})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rcq", description="Volume ray casting for Mitsuba 3 (rcq).")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a scene to EXR and PNG")
    r.add_argument("scene", help="Mitsuba XML scene, or a bundled scene's name (demo, iso, ...: rcq scenes)")
    r.add_argument("-o", "--output", required=True, help="output .exr (a .png is written beside it)")
    r.add_argument("-D", dest="define", action="append", metavar="NAME=VALUE",
                   help="fill the scene's <default name=...>, as Mitsuba's -D does")
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    r.set_defaults(func=cmd_render)

    w = sub.add_parser("sweep", help="render a grid of settings: images, differences, times, contact sheet")
    w.add_argument("scene", help="Mitsuba XML scene, or a bundled scene's name")
    w.add_argument("--param", action="append", metavar="NAME=V1,V2,...",
                   help="a raycast option or a scene <default> and its values; the first --param "
                        "is the one whose consecutive values are differenced")
    w.add_argument("-o", "--output", required=True, help="output folder")
    w.add_argument("--reference", action="append", metavar="NAME=VALUE",
                   help="settings of a reference render (e.g. samples_per_voxel=64): every render's error against it")
    w.add_argument("-D", dest="define", action="append", metavar="NAME=VALUE", help="fixed scene defaults")
    w.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    w.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    w.set_defaults(func=cmd_sweep)

    st = sub.add_parser("study", help="the report's experiments as one illustrated report (index.html)")
    st.add_argument("-o", "--output", required=True, help="output folder")
    st.add_argument("--quick", action="store_true", help="small images and fewer settings (under 3 minutes)")
    st.add_argument("--fresh", action="store_true",
                    help="redo every section (by default sections finished before, in DIR/.sections, are kept)")
    st.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    st.set_defaults(func=cmd_study)

    c = sub.add_parser("compare", help="raycast against volpath: statistical agreement and speed against error")
    c.add_argument("scene", help="a physical-mode scene (no TF), e.g. absorb or scatter (bundled) or an XML file")
    c.add_argument("-o", "--output", required=True, help="output folder")
    c.add_argument("--res", type=int, default=48, help="image size (default 48)")
    c.add_argument("--quick", action="store_true", help="fewer settings and samples")
    c.add_argument("-D", dest="define", action="append", metavar="NAME=VALUE", help="scene defaults")
    c.add_argument("--raycast", action="append", metavar="OPTION=VALUE",
                   help="raycast options for the agreement check, e.g. opacity_correction=false")
    c.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    c.set_defaults(func=cmd_compare)

    p = sub.add_parser("precision", help="the report's section 3 experiments: figs. 10-13, sqrt encoding")
    p.add_argument("scene", help="a fog scene with a <default name='fog'> (e.g. fog, bundled)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="fewer bit counts")
    p.add_argument("--samples-per-voxel", type=float, default=1.0, help="f (default 1)")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    p.set_defaults(func=cmd_precision)

    b = sub.add_parser("bits", help="bits that keep corrected opacities representable (report, section 3.3)")
    b.add_argument("--epsilon", type=float, required=True, help="smallest opacity (or 1 - largest), in (0, 1)")
    b.add_argument("--samples-per-voxel", type=float, required=True, help="f, samples per voxel (> 0)")
    b.set_defaults(func=cmd_bits)

    s = sub.add_parser("scenes", help="write the bundled scenes and their volume data (DIR/*.xml, DIR/data/*.vol)")
    s.add_argument("-o", "--output", "--out", default=None, metavar="DIR",
                   help="output folder (default: $RCQ_SCENES, else a per-user cache folder keyed by the "
                        "scenes' and generator's content, e.g. ~/.cache/rcq/scenes-<hash>)")
    s.set_defaults(func=cmd_scenes)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "spp", None) is not None and args.spp <= 0:
        print(f"rcq: error: --spp must be a positive integer (got {args.spp})", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except SystemExit:
        raise
    except KeyboardInterrupt:
        print("rcq: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # one clear line instead of a traceback
        print(f"rcq: error: {_friendly(exc)}", file=sys.stderr)
        if os.environ.get("RCQ_DEBUG"):
            raise
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
