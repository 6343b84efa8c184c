"""rcq precision: the report's figs. 10-13 and the sqrt encoding, measured."""

import json

import pytest

from rcq import cli
from tests.conftest import scene_path


@pytest.mark.slow
def test_precision_study_quick(tmp_path, capsys):
    """(review317: slow. The default run checks the same results of the same run, ``run_precision`` on fog.xml
    with ``quick``, in tests/test_study.py::test_quick_study, whose study's precision section is that run
    (:func:`check_precision_results` on its ``precision`` folder); the command's printed lines, ``fig. 10`` and
    ``sqrt encoding`` among them, by tests/test_review127.py's ``rcq precision fog --quick``. It took 17.3 s of
    the lead's loaded run of session 32.)"""
    out = tmp_path / "p"
    assert cli.main(["precision", scene_path("fog.xml"), "-o", str(out), "--quick"]) == 0
    printed = capsys.readouterr().out
    assert "fig. 10" in printed and "sqrt encoding" in printed
    check_precision_results(out)


def check_precision_results(out):
    """The files and numbers of ``rcq precision fog.xml --quick`` in folder ``out``."""
    for name in ("fig10_error_vs_bits.png", "fig10.csv", "fig11_fog_lsb.png", "fig12_13_buffers.png",
                 "sqrt_encoding.png", "sqrt.csv", "precision.json"):
        assert (out / name).stat().st_size > 100, name
    def refuse(name):  # strict JSON (RFC 8259): no NaN or Infinity, which Python's json writes by default
        raise AssertionError(f"precision.json holds {name}")

    res = json.load(open(out / "precision.json", encoding="utf-8"), parse_constant=refuse)
    for comp, c in res["fig10"]["curves"].items():
        # Error falls as bits rise (8 -> 24 bits, every count), from several LSBs to far below one; not
        # bit by bit (11 bits: 9.8 LSB, against 4.1 at 10), so every 4th count.
        assert c["bits"] == list(range(8, 25)), c["bits"]
        assert c["max"][0] > 1.0 and c["max"][-1] < 0.01, comp
        m4 = c["max"][::4]
        assert all(b <= a * 1.05 + 1e-3 for a, b in zip(m4, m4[1:], strict=False)), c["max"]
        assert c["mean"][-1] < c["mean"][0]
    # Figs. 12-13: the 8-bit buffer is off by more than an LSB, 16 bits by less.
    stats = {s["bits"]: s for s in res["fig12_13"]}
    assert stats[8]["max_lsb"] > 1.0 and stats[16]["max_lsb"] < 1.0
    # Section 3.4: sqrt at 8 bits beats linear 8 bits; linear 16 beats both.
    rows = {r[0]: r for r in res["sqrt"]["rows"]}
    assert rows["sqrt 8 bits"][2] < rows["linear 8 bits"][2]
    assert rows["linear 16 bits"][2] < rows["sqrt 8 bits"][2]
