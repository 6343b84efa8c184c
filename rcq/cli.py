"""The ``rcq`` command line: ``rcq render|sweep|compare|precision|bits|study|scenes ...``.

Exit status: 0 on success, 2 on an error (bad input or usage), 1 when
``compare`` finds raycast and volpath disagree, 130 on an interrupt.

The only module that parses command lines. Errors are printed as one line
``rcq: error: ...`` (usage errors included) and give exit status 2; a
missing or unusable libLLVM says what to install.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"rcq: error: {message} (see {self.prog} --help)\n")


def _defines(pairs, flag: str = "-D") -> dict:
    from rcq.errors import OptionError

    out = {}
    for item in pairs or []:
        k, sep, v = item.partition("=")
        if not sep or not k.strip():
            raise OptionError(f"{flag} expects name=value (got {item!r})")
        out[k.strip()] = v.strip()
    return out


def _one_line(text: str) -> str:
    """Mitsuba's multi-line messages as one line, their header kept, ``[file.cpp:123]`` markers dropped."""
    import re

    lines = [re.sub(r"\[[\w./-]+\.(?:cpp|h):\d+\]\s*", "", ln).strip() for ln in text.strip().splitlines()]
    return " ".join(ln for ln in lines if ln)


def _friendly(exc: BaseException) -> str:
    """The most useful line of an error, digging into Mitsuba's wrapped ones."""
    from rcq.errors import RcqError

    seen, visited = exc, set()
    while seen is not None and id(seen) not in visited:  # chains can loop
        if isinstance(seen, RcqError):
            return _one_line(str(seen))
        visited.add(id(seen))
        seen = seen.__cause__ or seen.__context__
    text = str(exc)
    for marker in ("OptionError: ", "SceneError: ", "BackendError: ", "RcqError: "):
        if marker in text:
            return text.rsplit(marker, 1)[1].strip().splitlines()[0]
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.strerror or exc}: {exc.filename!r}"
    return _one_line(text) or type(exc).__name__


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


def _start(args) -> None:
    """Variant, thread count and progress bars, before any work."""
    import rcq
    from rcq.analysis import progress

    rcq.set_variant(args.variant)
    if getattr(args, "threads", None) is not None:
        import drjit as dr

        dr.set_thread_count(args.threads)
    progress.configure(sys.stderr.isatty() and not getattr(args, "quiet", False))


def _say(args):
    from rcq.analysis import progress

    return (lambda line: None) if getattr(args, "quiet", False) else progress.say


def cmd_render(args) -> int:
    from rcq.errors import OptionError
    from rcq.io import images as io
    from rcq.io.scene import load_scene_with, render

    out = args.output
    if not out.lower().endswith(".exr"):
        raise OptionError(f"-o must name an .exr file (got {out!r}; a .png is written beside it)")
    if os.path.isdir(out):
        raise OptionError(f"-o names a folder ({out!r}); give an .exr file name")
    _start(args)
    opts = {k: _typed(v) for k, v in _defines(args.raycast, "--raycast").items()}
    scene = load_scene_with(_scene_file(args.scene), _defines(args.define))
    if opts:
        renderer = getattr(scene.integrator(), "renderer", None)
        if renderer is None:
            raise OptionError(f"--raycast sets options of the raycast integrator; this scene's integrator is "
                              f"{type(scene.integrator()).__name__}")
        renderer.set_options(**opts)
    t0 = time.perf_counter()
    img = render(scene, spp=args.spp)
    seconds = time.perf_counter() - t0
    io.write_exr(out, img)
    png = os.path.splitext(out)[0] + ".png"
    io.write_png(png, img)
    h, w = img.shape[:2]
    print(f"rendered {args.scene} at {w}x{h} in {seconds:.3f} s -> {out}, {png}")
    return 0


def cmd_sweep(args) -> int:
    from rcq.analysis.sweep import parse_param, run_sweep

    _start(args)
    params = [parse_param(p) for p in args.param or []]
    result = run_sweep(_scene_file(args.scene), params, args.output, defines=_defines(args.define), spp=args.spp,
                       reference=_defines(args.reference, "--reference") or None, progress=_say(args),
                       fresh=args.fresh)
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
    from rcq.analysis.compare import format_table, run_compare

    _start(args)
    opts = {k: _typed(v) for k, v in _defines(args.raycast, "--raycast").items()}
    res = run_compare(_scene_file(args.scene), args.output, res=args.res, quick=args.quick,
                      defines=_defines(args.define), raycast_options=opts, progress=_say(args))
    print(format_table(res))
    verdict = res["agreement"]
    print(f"{'PASS' if verdict['passed'] else 'FAIL'}: raycast and volpath "
          f"{'agree' if verdict['passed'] else 'disagree'} (see {args.output}/t_image.png)")
    return 0 if verdict["passed"] else 1


def cmd_study(args) -> int:
    from rcq.analysis.study import run_study

    _start(args)
    res = run_study(args.output, quick=args.quick, fresh=args.fresh, progress=_say(args))
    bad = [c for c in res["claims"] if c["agree"] == "no"]
    print(f"{len(res['claims'])} claims, {len(bad)} not reproduced; {res['seconds']:.0f} s -> "
          f"{args.output}/index.html, results.json")
    return 0


def cmd_precision(args) -> int:
    import json

    from rcq.analysis.precision_study import run_precision

    _start(args)
    res = run_precision(_scene_file(args.scene), args.output, quick=args.quick, f=args.samples_per_voxel,
                        progress=_say(args))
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


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer (got {text!r})") from None
    if n <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer (got {text!r})")
    return n


def _common(p) -> None:
    """Options of every sub-command that renders."""
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: llvm_ad_rgb)")
    p.add_argument("-t", "--threads", type=_positive, default=None, metavar="N",
                   help="render threads, as Mitsuba's -t (default: one per core)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bar and no per-step lines (bars are shown only on a terminal)")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="rcq", description="Volume ray casting for Mitsuba 3 (rcq).")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a scene to EXR and PNG")
    r.add_argument("scene", help="Mitsuba XML scene, or a bundled scene's name (demo, iso, ...: rcq scenes)")
    r.add_argument("-o", "--output", required=True, help="output .exr (a .png is written beside it)")
    r.add_argument("-D", dest="define", action="append", metavar="NAME=VALUE",
                   help="fill the scene's <default name=...>, as Mitsuba's -D does")
    r.add_argument("--spp", type=_positive, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("--raycast", action="append", metavar="OPTION=VALUE",
                   help="raycast options beyond the scene's defaults, e.g. samples_per_voxel=8 (see README)")
    _common(r)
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
    w.add_argument("--spp", type=_positive, default=None, help="samples per pixel (default: the scene's)")
    w.add_argument("--fresh", action="store_true",
                   help="replace what DIR holds (by default images whose key matches are kept, others redone)")
    _common(w)
    w.set_defaults(func=cmd_sweep)

    st = sub.add_parser("study", help="the report's experiments as one illustrated report (index.html)")
    st.add_argument("-o", "--output", required=True, help="output folder")
    st.add_argument("--quick", action="store_true", help="small images and fewer settings (under 3 minutes)")
    st.add_argument("--fresh", action="store_true",
                    help="redo every section (by default sections finished before with the same key, "
                         "in DIR/.sections, are kept)")
    _common(st)
    st.set_defaults(func=cmd_study)

    c = sub.add_parser("compare", help="raycast against volpath: statistical agreement and speed against error")
    c.add_argument("scene", help="a physical-mode scene (no TF), e.g. absorb or scatter (bundled) or an XML file")
    c.add_argument("-o", "--output", required=True, help="output folder")
    c.add_argument("--res", type=_positive, default=48, help="image size (default 48)")
    c.add_argument("--quick", action="store_true", help="fewer settings and samples")
    c.add_argument("-D", dest="define", action="append", metavar="NAME=VALUE", help="scene defaults")
    c.add_argument("--raycast", action="append", metavar="OPTION=VALUE",
                   help="raycast options for the agreement check, e.g. opacity_correction=false")
    _common(c)
    c.set_defaults(func=cmd_compare)

    p = sub.add_parser("precision", help="the report's section 3 experiments: figs. 10-13, sqrt encoding")
    p.add_argument("scene", help="a fog scene with a <default name='fog'> (e.g. fog, bundled)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="fewer bit counts")
    p.add_argument("--samples-per-voxel", type=float, default=1.0, help="f (default 1)")
    _common(p)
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
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # usage errors (one line, printed) and --help
            return exc.code if isinstance(exc.code, int) else 2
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
