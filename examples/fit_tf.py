"""Recover a transfer function from images, the Mitsuba way (DiffDVR's experiment, small).

Run:  python examples/fit_tf.py [--res 64] [--iterations 80]   (RCQ_VARIANT=cuda_ad_rgb: on a GPU)

1. Load a scene whose integrator is ``raycast`` with a linear TF (here the
   bundled ``demo``: a blobby volume, six control points), rays marched to
   their end (``termination=0``: the gradient of the uncut image).
2. Render target images from a few cameras with the TF as it is: this is the
   "known" TF we pretend not to know.
3. Replace the TF's colours and opacities by a flat start (grey, faint).
4. Fit them with Adam: render each view with ``mi.render(scene, params)``,
   take the squared error against its target, ``dr.backward``; one Adam step
   per iteration; clamp to the TF's allowed range, the opacities to [1e-6, 1]
   (at 0 a point's gradient is 0 and it could not rise again), and
   ``params.update(opt)``.
5. Print how close the fitted TF is and write ``fit_tf.png`` (opacity
   curves) and ``fit_tf.json`` (the fitted TF, usable as ``tf="fit_tf.json"``
   in a scene or ``rcq render scan.nii.gz --preset fit_tf.json``).

The same loop is ``rcq fit SCENE TARGET.exr ... -o DIR`` on the command line
and :func:`rcq.analysis.fit.fit_tf` in Python; this file spells it out.
"""

import argparse
import json

import numpy as np

import rcq

rcq.set_variant()  # $RCQ_VARIANT (cuda_ad_rgb on an NVIDIA GPU), else llvm_ad_rgb on the CPU
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import rcq.scenes  # noqa: E402
from rcq.analysis.fit import orbit_sensors, tf_error  # noqa: E402
from rcq.io.scene import load_scene  # noqa: E402
from rcq.optics.transfer import LinearTF  # noqa: E402


def positive(kind):
    """An argparse type: a number of ``kind`` above 0 (0 views or iterations would fit nothing)."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {'an integer' if kind is int else 'a number'} "
                                             f"(got {text!r})") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be above 0 (got {text!r})")
        return value
    return parse


ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("--res", type=positive(int), default=64)
ap.add_argument("--views", type=positive(int), default=4)
ap.add_argument("--iterations", type=positive(int), default=80)
ap.add_argument("--lr", type=positive(float), default=0.03)
args = ap.parse_args()

# 1. The scene; the demo's camera looks along y-up, so orbit about y.
scene = load_scene(rcq.scenes.path("demo.xml"), res=str(args.res), f="1")
# Every ray marched to its end (termination 0), as DiffDVR and rcq fit do: at raycast's default (1e-3) what lies
# behind the cut has no gradient (README, "Gradients") and raycast warns so.
scene.integrator().set_options(termination=0.0)
truth = np.array(scene.integrator().options.tf.points)  # (K, 5): value, r, g, b, opacity
sensors = orbit_sensors(args.views, args.res, radius=4.5, elevation=20, fov=32, up=(0, 1, 0))
# orbit_sensors circles the z axis; for a y-up scene that is a set of views from around and above.

# 2. Targets with the true TF (a few samples per pixel: the fit itself uses 1).
targets = [mi.TensorXf(np.array(mi.render(scene, sensor=s, spp=4))[..., :3]) for s in sensors]

# 3. The flat start, through mi.traverse: the integrator's TF control points are parameters.
params = mi.traverse(scene)
kc = [k for k in params.keys() if k.endswith("tf_points_color")][0]
ka = [k for k in params.keys() if k.endswith("tf_points_alpha")][0]
n = len(truth)
params[kc] = mi.Color3f(*(np.full(n, 0.5, np.float32),) * 3)
params[ka] = mi.Float(np.full(n, 0.05, np.float32))
params.update()

# 4. Adam.
opt = mi.ad.Adam(lr=args.lr)
opt[kc], opt[ka] = params[kc], params[ka]
params.update(opt)
for it in range(args.iterations):
    total = 0.0
    for i, s in enumerate(sensors):
        img = mi.render(scene, params, sensor=s, spp=1, seed=it * len(sensors) + i)
        loss = dr.mean(dr.square(img[:, :, :3] - targets[i]), axis=None) / len(sensors)
        dr.backward(loss)  # gradients accumulate over the views
        total += float(loss.array[0])
    opt.step()
    # opacities floored at 1e-6, not 0: at 0 a point's gradient is the clamped side's, 0, and a point at 0 between
    # points at 0 could never rise again (rcq fit's --alpha-floor; README, "Fitting")
    opt[kc], opt[ka] = dr.clip(opt[kc], 0.0, 1.0), dr.clip(opt[ka], 1e-6, 1.0)
    params.update(opt)
    if it % 10 == 0 or it == args.iterations - 1:
        print(f"iteration {it:3d}: image MSE {total:.3g}")

# 5. How close, and the outputs.
fitted = np.array(scene.integrator().options.tf.points)
data = np.array(params[[k for k in params.keys() if k.endswith("sigma_t.data")][0]])
err = tf_error(fitted, truth, data)
print(f"TF error where the data are (histogram-weighted RMS): opacity {err['alpha_hist']:.3f}, "
      f"premultiplied colour {err['color_hist']:.3f}")
print("true opacities  ", np.round(truth[:, 4], 3))
print("fitted opacities", np.round(fitted[:, 4], 3))
with open("fit_tf.json", "w", encoding="utf-8") as fh:
    json.dump(LinearTF(fitted).to_json(), fh, indent=1)
from rcq.analysis.fit import tf_plot  # noqa: E402

start = truth.copy()
start[:, 1:4], start[:, 4] = 0.5, 0.05
tf_plot({"true": truth, "start": start, "fitted": fitted}, "fit_tf.png")
print("wrote fit_tf.json and fit_tf.png")
