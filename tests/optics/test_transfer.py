"""Transfer functions: kernel against float64 twin, and validation."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.optics.transfer import LinearTF, WindowTF, from_json, parse_points


def _random_linear(rng, k):
    x = np.sort(rng.uniform(0, 100, k))
    x[1:] += np.arange(1, k) * 1e-3  # strictly increasing, some segments steep
    return LinearTF(np.c_[x, rng.uniform(0, 1, (k, 4))])


@pytest.mark.parametrize("k", [1, 2, 5, 16])
def test_linear_tf_matches_twin(rng, k):
    tf = _random_linear(rng, k)
    v = np.concatenate([rng.uniform(-20, 120, 5000), tf.points[:, 0]]).astype(np.float32)
    c, a = tf.eval(mi.Float(v))
    rgb_ref, a_ref = tf.eval_ref(v.astype(np.float64))
    # float32 c_k + s_k (v - x_k): error of a few ulps of the values (<= 1),
    # plus the slope times the rounding of v - x_k (|v| <= 120: 1e-5 abs);
    # the steepest random segment has slope below 1/1e-3, hence 1e-2 worst case.
    slopes = np.zeros(1)
    if k > 1:
        slopes = np.abs(np.diff(tf.points[:, 1:], axis=0) / np.diff(tf.points[:, 0])[:, None])
    tol = 1e-6 + 2e-5 * slopes.max()
    assert np.abs(np.array(a) - a_ref).max() <= tol
    assert np.abs(np.array(c).T - rgb_ref).max() <= tol


def test_window_tf_matches_twin(rng):
    tf = WindowTF(69.2, 70.8, color=(1, 0.5, 0.25), alpha=0.75, outside_color=(0.1, 0.2, 0.3))
    v = np.concatenate([rng.uniform(60, 80, 5000), [69.2, 70.8, 69.19999, 70.80001]]).astype(np.float32)
    c, a = tf.eval(mi.Float(v))
    rgb_ref, a_ref = tf.eval_ref(v.astype(np.float64))
    np.testing.assert_array_equal(np.array(a), a_ref.astype(np.float32))
    np.testing.assert_allclose(np.array(c).T, rgb_ref, atol=1e-7)


def test_window_tf_is_rectangular():
    tf = WindowTF(1.0, 2.0, alpha=1.0)
    _, a = tf.eval(mi.Float([0.999, 1.0, 1.5, 2.0, 2.001]))
    assert np.array(a).tolist() == [0.0, 1.0, 1.0, 1.0, 0.0]


def test_parse_points_forms():
    pts = parse_points("0 0 0 0 0; 1, 1, 1, 1, 1\n 2: 0.5 0.5 0.5 0.5")
    assert pts.shape == (3, 5) and pts[2, 0] == 2.0


@pytest.mark.parametrize(
    "points, words",
    [
        ([[1, 0, 0, 0, 0], [0, 1, 1, 1, 1]], "increasing"),
        ([[0, 0, 0, 0, 0], [0, 1, 1, 1, 1]], "increasing"),
        ([[0, 0, 0, 0, 0], [np.nan, 1, 1, 1, 1]], "finite"),
        ([[0, 0, 0, 0, 1.5]], "[0, 1]"),
        ([[0, 0, 0, -0.1, 1]], "[0, 1]"),
        ([[0, 0, 0, np.nan, 1]], "finite"),
        ([[0, 0, 0, 0]], "5 numbers"),
        ([], "5 numbers"),
    ],
)
def test_linear_tf_rejects_bad_points(points, words):
    with pytest.raises(OptionError, match=None) as err:
        LinearTF(points)
    assert words in str(err.value)


@pytest.mark.parametrize("text", ["", "0 0 0 0", "0 0 0 0 zero", ";;"])
def test_parse_points_rejects_malformed(text):
    with pytest.raises(OptionError, match="tf_points"):
        parse_points(text)


def test_window_validation():
    with pytest.raises(OptionError, match="lo <= hi"):
        WindowTF(2.0, 1.0)
    with pytest.raises(OptionError, match="finite"):
        WindowTF(float("nan"), 1.0)
    with pytest.raises(OptionError, match="alpha"):
        WindowTF(0.0, 1.0, alpha=2.0)
    with pytest.raises(OptionError, match="color"):
        WindowTF(0.0, 1.0, color=(1, 2))


def test_json_round_trip():
    for tf in (LinearTF([[0, 0, 0, 0, 0], [1, 1, 0.5, 0.25, 0.125]]), WindowTF(3, 4, alpha=0.5)):
        again = from_json(tf.to_json())
        assert again.to_json() == tf.to_json()
    with pytest.raises(OptionError, match="type"):
        from_json({"type": "spline"})
    with pytest.raises(OptionError, match="lacks"):
        from_json({"type": "window", "lo": 1})


def test_range_errors_name_the_row_the_channel_and_the_value(rng):
    import pytest

    from rcq.errors import OptionError
    from rcq.optics.transfer import LinearTF, WindowTF

    pts = [[0.0, 0, 0, 0, 0], [0.5, 0.2, 0.3, 0.4, 0.5], [1.0, 1, 1, 1, 1]]
    row, col = int(rng.integers(0, 3)), int(rng.integers(1, 5))
    bad = [list(p) for p in pts]
    bad[row][col] = 1.5
    name = ("r", "g", "b", "alpha")[col - 1]
    with pytest.raises(OptionError) as info:
        LinearTF(bad)
    msg = str(info.value)
    assert msg == (f"transfer function: control point {row + 1} (value {pts[row][0]:g}): {name} must lie in "
                   "[0, 1] (got 1.5)")
    bad[row][col] = float("nan")
    with pytest.raises(OptionError, match=f"control point {row + 1} .*{name} must be finite"):
        LinearTF(bad)
    with pytest.raises(OptionError) as info:  # colours: a plain list, on one line
        WindowTF(0.0, 1.0, color=(2.0, 0.0, 0.0))
    assert "\n" not in str(info.value) and "[2.0, 0.0, 0.0]" in str(info.value)
