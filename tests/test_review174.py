"""review174: the time a sweep's progress lines say is left follows each remaining job's expected cost.

review165 saw ``rcq sweep`` say "about 1 s left" at 11 of 14 with more than 6 s still to go: the estimate was the
mean pace so far times the jobs left, and the jobs left were the costly ones (the larger samples_per_voxel).
"""

from __future__ import annotations

import re
import types

import pytest

from rcq import cli
from rcq.analysis.sweep import cost_defines, cost_time_left, estimate_left, job_cost, time_left

# 14 jobs, f doubling every second job (a sweep of f over 7 values and a second parameter of 2), each taking
# 0.3 + 0.1 f seconds: 0.35 s at f=0.5 to 3.5 s at f=32.
F = [v for v in [0.5, 1, 2, 4, 8, 16, 32, 64] for _ in range(2)][:14]
T = [0.3 + 0.1 * v for v in F]


def test_the_estimate_follows_each_jobs_cost_where_the_old_mean_pace_ran_low():
    """A sweep of 14 jobs whose times grow with f (0.3 + 0.1 f s, f from 0.5 to 32): at 11 of 14, 8.0 s
    done and 8.9 s left (one job at f=16, 1.9 s, two at f=32, 3.5 s each), the mean pace (8.0 s / 11 a job,
    3 jobs: 2.2 s) said "about 2 s left"; the fit of t = a + b f on the 11 done (exact here: a = 0.3,
    b = 0.1) says 8.9 s, "about 9 s left". From three jobs done on (two costs or more), the fit's
    prediction is the truth to rounding (no scatter in the times: its range is one number); the old estimate
    was low by a factor of 3.4 to 4.4 at every point (4.0 s for 15.8 s at 3 of 14)."""
    for k in range(3, len(F)):
        truth = sum(T[k:])
        lo, hi = estimate_left(T[:k], F[:k], F[k:])
        assert lo == pytest.approx(truth, rel=1e-9) and hi == pytest.approx(truth, rel=1e-9), (k, lo, hi, truth)
        old = sum(T[:k]) / k * (len(F) - k)
        assert old < truth / 3, (k, old, truth)  # what the mean pace said
    assert time_left(sum(T[:11]), 11, 14) == ", about 2 s left"  # the old line at 11 of 14
    assert cost_time_left(T[:11], F[:11], F[11:]) == ", about 9 s left"  # 8.9 s to go


def test_with_too_few_jobs_done_to_tell_the_costs_apart_the_estimate_is_a_range_that_holds_the_truth():
    """After the first job (f=0.5, 0.35 s) or the first two (both f=0.5), the time per job and the time per
    unit of f cannot be told apart: the rest (16.6 s) lies between the mean pace (13 jobs x 0.35 s = 4.55 s)
    and the pace per unit of f (0.7 s per f x 126.5 = 88.6 s, all of it per f). The line says both, "about 5
    to 89 s left", where it said "about 5 s left"; the truth lies in it."""
    for k in (1, 2):
        lo, hi = estimate_left(T[:k], F[:k], F[k:])
        per_job, per_f = 0.35 * (14 - k), 0.35 / 0.5 * sum(F[k:])
        assert lo == pytest.approx(per_job) and hi == pytest.approx(per_f) and lo < sum(T[k:]) < hi
    assert cost_time_left(T[:1], F[:1], F[1:]) == ", about 5 to 89 s left"
    assert time_left(T[0], 1, 14) == ", about 5 s left"


def test_jobs_of_one_cost_are_said_as_before_and_nothing_at_the_end():
    """A sweep whose jobs cost the same (an order, a TF): 3 jobs of 10 s done of 5: 20 s left, as the mean
    pace said (the two paces are one); 3 done of 3: nothing left, "" as before; 1 of 3 done in 10 s: 20 s."""
    assert cost_time_left([10, 10, 10], [2, 2, 2], [2, 2]) == ", about 20 s left" == time_left(30, 3, 5)
    assert cost_time_left([10], [4], [4, 4]) == ", about 20 s left" == time_left(10, 1, 3)
    assert cost_time_left([10, 10, 10], [2, 2, 2], []) == "" and cost_time_left([], [], [1]) == ""
    # the same cost written another way (a float's rounding) is one cost
    assert estimate_left([1.0, 1.0], [0.1 + 0.2, 0.3], [0.3]) == pytest.approx((1.0, 1.0), rel=1e-12)


def test_scattered_times_give_a_range_around_the_truth():
    """The same 14 jobs with their times scattered by fixed factors from 0.8 to 1.25 (a shared machine): from
    three done on, the line is a range that holds the truth (``about 6 to 9 s left`` at 11 of 14, 9.1 s to
    go: 6.2 to 9.2 s; "about 11 to 25 s left" at 7 of 14, 13.6 s to go), at most 10 times the truth; the old
    mean pace said 2 s at 11 of 14, 3 s at 7."""
    scatter = [1.1, 0.85, 1.2, 0.95, 1.05, 0.8, 1.25, 0.9, 1.0, 1.15, 0.8, 1.2, 0.9, 1.05]
    t = [x * s for x, s in zip(T, scatter, strict=True)]
    for k in range(3, len(F)):
        truth = sum(t[k:])
        lo, hi = estimate_left(t[:k], F[:k], F[k:])
        assert lo <= truth <= hi, (k, lo, hi, truth)
        assert hi < 10 * truth, (k, hi, truth)  # a range, not everything
    lo, hi = estimate_left(t[:11], F[:11], F[11:])
    assert 6 < lo < 9 < hi < 10, (lo, hi)
    assert re.fullmatch(r", about \d+ to \d+ s left", cost_time_left(t[:11], F[:11], F[11:]))


def test_a_ranges_words():
    """Within 25 % (or the same when written) one number, their middle; else both, in one unit where they
    share it; minutes past 2 min, hours past 2 h, as time_left says them."""
    assert cost_time_left([10, 20, 30], [1, 2, 3], [1]) == ", about 10 s left"  # exact fit, a = 0, b = 10
    assert cost_time_left([10, 30], [1, 3], [1]) == ", about 10 to 20 s left"  # two done: up to the mean pace
    assert estimate_left([10], [1], [1, 5]) == (20, 60)  # 2 jobs of 10 s; 6 units of f at 10 s each
    assert cost_time_left([10], [1], [1, 5]) == ", about 20 to 60 s left"
    assert cost_time_left([30], [1], [1, 5]) == ", about 60 s to 3 min left"
    assert cost_time_left([3600], [1], [1, 1, 3]) == ", about 3.0 to 5.0 h left"


def test_a_jobs_expected_cost_is_its_samples():
    """iso.xml fills in samples_per_voxel from ``$f``, width and height from ``$res``, sample_count from
    ``$spp``: f=4 at res=8 (64 pixels) with the sweep's spp 2 costs 4 x 64 x 2 = 512, res=16 four times that;
    a raycast option samples_per_voxel=3 (``--param samples_per_voxel=3``) 3; the sweep's spp given, the
    scene's spp define is not used; what is not a number (a TF's name) or not a cost counts 1."""
    roles = cost_defines(_iso())
    assert roles == {"f": ["samples_per_voxel"], "res": ["width", "height"], "spp": ["sample_count"]}
    spec = {"opts": {"tf": "fog.json"}, "spp": 2, "scene_defs": {"res": "8", "f": "4", "spp": "16"}}
    assert job_cost(spec, roles) == 512
    assert job_cost(dict(spec, scene_defs={"res": "16", "f": "4"}), roles) == 2048
    assert job_cost(dict(spec, spp=None), roles) == 4 * 64 * 16
    assert job_cost({"opts": {"samples_per_voxel": 3.0, "order": "post"}, "spp": None,
                     "scene_defs": {"res": "big", "scale": 6}}, roles) == 3
    assert job_cost(spec) == 2  # no defines known: the sweep's spp alone


def test_a_sweeps_lines_with_a_fake_clock_say_the_time_its_costlier_renders_take(tmp_path, capsys, monkeypatch):
    """``rcq sweep iso --param f=0.5,1,2,4,8 -D res=8`` with a fake clock on which each render takes
    0.5 + f seconds (1, 1.5, 2.5, 4.5, 8.5 s): the lines said "about 4 s left" after 1 and 2 (16 and 14.5 s
    to go), after 3 of 5 (5 s in, 13 s to go) "about 3 s left" (the mean pace, 5/3 s a job), after 4 (9.5 s,
    8.5 s to go) "about 2 s left". Now "about 4 to 30 s left" and "about 4 to 23 s left" (one cost, then
    two: ranges that hold the truth), then "about 13 s left" and "about 9 s left" (the fit of 0.5 + f, exact:
    13 s and 8.5 s)."""
    import rcq.analysis.sweep as sweep

    clock = [1000.0]
    real = sweep.render_combination

    def render(spec):
        out = real(spec)
        clock[0] += 0.5 + float(spec["scene_defs"]["f"])
        return out

    monkeypatch.setattr(sweep, "render_combination", render)
    monkeypatch.setattr(sweep, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    assert cli.main(["sweep", "iso", "--param", "f=0.5,1,2,4,8", "-D", "res=8", "-o", str(tmp_path / "sw")]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert len(lines) == 5, lines
    said = [re.search(r"elapsed(, about (\d+) (?:s )?(?:to (\d+) )?s left)?$", ln) for ln in lines]
    truth = [16.0, 14.5, 13.0, 8.5]
    for m, left in zip(said[:2], truth[:2], strict=True):
        assert m.group(3) is not None and int(m.group(2)) <= left <= int(m.group(3)), (m.group(0), left)
    for m, left in zip(said[2:4], truth[2:], strict=True):  # one number, the truth's to rounding
        assert m.group(3) is None and abs(int(m.group(2)) - left) <= 0.5 + 1e-9, (m.group(0), left)
    assert said[4].group(1) is None  # the last: nothing left


def test_a_fits_lines_say_the_time_left_at_the_pace_after_its_first_iteration(tmp_path, capsys, monkeypatch):
    """``rcq fit demo target.exr --iterations 20 -o DIR > fit.log`` on a fake clock: the first iteration takes
    10 s (the scene's load, the kernels' compilation), each later one 1 s. Its lines said ``[k/20] loss L; S
    s elapsed`` and nothing of the time left (a 500-iteration fit: how far, not how long). Now each line but
    the last ends in the time the rest take at the pace since the first: after 2 of 20 (11 s elapsed) "about
    18 s left", 18 s to go (the mean pace, 5.5 s an iteration, would say 99 s); after 10, "about 10 s left"."""
    import rcq.analysis.fit as fit

    clock = [500.0]
    fake = types.SimpleNamespace(perf_counter=lambda: clock[0], monotonic=lambda: clock[0], sleep=lambda s: None)

    def run_fit(path, targets, output, *, iterations, progress, **kw):
        for i in range(iterations):
            clock[0] += 10.0 if i == 0 else 1.0
            progress(1.0 / (i + 1))
        res = types.SimpleNamespace(keys=["tf.values"], seconds_per_iteration=lambda: 1.0, loss=[1.0, 0.05],
                                    psnr_db=[10.0, 30.0])
        return {"result": res, "tf": str(tmp_path / "tf.json"), "loss": str(tmp_path / "loss.png")}

    monkeypatch.setattr(fit, "run_fit", run_fit)
    monkeypatch.setattr(cli, "time", fake)
    target = tmp_path / "target.exr"
    target.write_bytes(b"")  # not read: the fit is the fake's
    assert cli.main(["fit", "demo", str(target), "--iterations", "20", "-o", str(tmp_path / "fit")]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("[")]
    assert [ln.split("]")[0] + "]" for ln in lines] == [f"[{k}/20]" for k in range(2, 21, 2)], lines
    for ln in lines[:-1]:
        k = int(ln[1:].split("/")[0])
        elapsed, to_go = 10 + (k - 1), 20 - k  # seconds on the fake clock, and of the iterations left
        assert ln.endswith(f"; {elapsed} s elapsed, about {to_go} s left"), ln
    assert lines[-1].endswith("; 29 s elapsed"), lines[-1]


def test_a_sweeps_bar_on_a_terminal_says_the_time_left_by_cost_not_tqdms_mean_pace(tmp_path, capsys, monkeypatch):
    """The same fake-clock sweep (f=0.5,1,2,4,8, 0.5 + f s a render) with its bar drawn (a terminal): tqdm's
    own ``[elapsed<remaining, rate]`` was the mean pace of its steps (the same low figure the lines gave).
    Now the bar has no tqdm estimate and its postfix carries the lines' (``3/5 [00:00, about 13 s left]``, where
    it showed the name of the render just done)."""
    import rcq.analysis.sweep as sweep
    from rcq.analysis import progress

    clock = [1000.0]
    real = sweep.render_combination

    def render(spec):
        out = real(spec)
        clock[0] += 0.5 + float(spec["scene_defs"]["f"])
        return out

    monkeypatch.setattr(sweep, "render_combination", render)
    monkeypatch.setattr(sweep, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    progress.configure(True)
    try:
        sweep.run_sweep(_iso(), [("f", ["0.5", "1", "2", "4", "8"])],
                        str(tmp_path / "sw"), defines={"res": "8"}, progress=progress.say)
    finally:
        progress.configure(False)
    err = capsys.readouterr().err.split("differences:")[0]  # the sweep's bar (the differences' bar keeps tqdm's)
    # each count with the time left it gives
    assert re.search(r"3/5 \[[^]]*about 13 s left\]", err) and re.search(r"4/5 \[[^]]*about 9 s left\]", err), err
    assert "<" not in err and "render/s" not in err and "s/render" not in err, err  # no tqdm estimate nor rate


def _iso() -> str:
    import rcq.scenes

    return rcq.scenes.path("iso.xml")
