"""Section 3.3's bit requirements: the formulas against brute force."""

import math

import pytest

from rcq import cli
from rcq.errors import OptionError
from rcq.optics import precision as pr


@pytest.mark.parametrize("rounding", ["truncate", "nearest"])
def test_formulas_match_brute_force(rng, rounding):
    for _ in range(3000):
        eps = 10.0 ** rng.uniform(-15, -1e-3)
        f = float(2.0 ** rng.uniform(-4, 6))  # eps^(1/f) >= 1e-240: within float64
        assert pr.bits_supersampling(eps, f, rounding) == pr.bits_supersampling_brute(eps, f, rounding), (eps, f)
        assert pr.bits_subsampling(eps, f, rounding) == pr.bits_subsampling_brute(eps, f, rounding), (eps, f)


def test_report_examples():
    # 8-bit fog: epsilon = 2^-8 at one sample per voxel needs 8 bits (the
    # LSB itself); at f = 4 alpha' = 1 - (1 - 2^-8)^(1/4) ~ 2^-10, 10 bits.
    assert pr.bits_supersampling(2**-8, 1.0) == 8
    assert pr.bits_supersampling(2**-8, 4.0) == 10
    # Subsampling at f = 1/2: the transmittance eps^2 must keep an LSB:
    # eps = 2^-8 -> 2^-16 -> 16 bits; the report's printed (1/f) log2 eps = -16
    # is this number without its sign.
    assert pr.bits_subsampling(2**-8, 0.5) == 16
    assert math.ceil(abs((1 / 0.5) * math.log2(2**-8))) == 16


def test_bits_cli(capsys):
    assert cli.main(["bits", "--epsilon", "0.00390625", "--samples-per-voxel", "4"]) == 0
    out = capsys.readouterr().out
    assert "supersampling: the report's rule (truncation) needs 10 bits" in out
    assert cli.main(["bits", "--epsilon", "1.5", "--samples-per-voxel", "4"]) == 2
    assert "'epsilon' must lie in (0, 0.5]" in capsys.readouterr().err
    # Above 1/2 the range [epsilon, 1 - epsilon] is empty: 0.7 printed a smallest opacity (0.7) above the
    # largest (0.3) and bit counts for both; refused now. 1/2 itself is the one opacity 0.5, still a range.
    assert cli.main(["bits", "--epsilon", "0.7", "--samples-per-voxel", "2"]) == 2
    assert "'epsilon' must lie in (0, 0.5]" in capsys.readouterr().err
    assert cli.main(["bits", "--epsilon", "0.5", "--samples-per-voxel", "2"]) == 0
    capsys.readouterr()
    with pytest.raises(OptionError, match="samples_per_voxel"):
        pr.bits_subsampling(0.1, 0.0)
