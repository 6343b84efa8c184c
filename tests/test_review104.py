r"""review104: a researcher's run of the rcq commands into folders that already hold things.

Each test is one step of that walk, its docstring what happened before the fix and what happens now.
"""

from __future__ import annotations

import os

import pytest

from rcq import cli


def _target(tmp_path, capsys) -> str:
    target = str(tmp_path / "target.exr")
    assert cli.main(["render", "demo", "-D", "res=8", "-o", target]) == 0
    capsys.readouterr()
    return target


def test_fit_into_a_folder_whose_tf_json_is_a_folder_is_refused_before_fitting(tmp_path, capsys):
    """``rcq fit demo target.exr -o ff`` where ``ff/tf.json`` is a folder (an earlier tool's output, a mistake).

    Before: the fit ran all its iterations (``[1/3] ... [3/3] loss 0.05`` on stderr), then stopped with
    ``rcq: error: Is a directory: 'ff/tf.json'`` (exit 2): the work lost, and nothing said what to do. Now it is
    refused before the first iteration, naming the file and what to do (remove it or give -o another name), and
    the fit writes none of its files there."""
    target = _target(tmp_path, capsys)
    out = tmp_path / "ff"
    (out / "tf.json").mkdir(parents=True)
    rc = cli.main(["fit", "demo", target, "-D", "res=8", "-o", str(out), "--iterations", "3", "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "tf.json" in err and "a folder of that name is in the way" in err and "-o another" in err, err
    assert "Is a directory" not in err
    assert sorted(os.listdir(out)) == ["tf.json"]  # no before_0.png, target_0.png, loss.png: refused first


def test_fit_refuses_a_folder_where_a_view_image_goes(tmp_path, capsys):
    """``ff/after_0.png`` a folder: the fit's own per-view image. Before: the iterations ran and the write failed
    (``Is a directory``); now refused first, naming ``after_0.png``."""
    target = _target(tmp_path, capsys)
    out = tmp_path / "ff"
    (out / "after_0.png").mkdir(parents=True)
    rc = cli.main(["fit", "demo", target, "-D", "res=8", "-o", str(out), "--iterations", "2", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "after_0.png" in err and "in the way" in err, err
    assert sorted(os.listdir(out)) == ["after_0.png"]


def test_study_into_a_folder_whose_index_html_is_a_folder_says_what_to_do(tmp_path, capsys):
    """``rcq study -o site --quick`` where ``site/index.html`` is a folder.

    Before: ``rcq: error: Is a directory: 'site/index.html'`` (Python's words; the study removes an earlier
    page before its first section and hit the folder), and ``site/.sections/`` was made. Now refused before the
    folder is touched, saying that a folder is in the way of the page and what to do."""
    out = tmp_path / "site"
    (out / "index.html").mkdir(parents=True)
    rc = cli.main(["study", "-o", str(out), "--quick", "-q"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "index.html" in err and "a folder of that name is in the way" in err and "-o another" in err, err
    assert sorted(os.listdir(out)) == ["index.html"]  # no .sections/


@pytest.mark.parametrize("name", ["compare", "precision"])
def test_study_refuses_a_file_where_its_subfolder_goes_before_any_section(tmp_path, capsys, name):
    """``site/compare`` (or ``site/precision``) a file where the study writes its volpath check's (its
    precision section's) tables and figures. Before: the eight sections ahead of it ran (about 30 s of the
    quick study), then ``cannot make the output folder``; now refused before the first section."""
    out = tmp_path / "site"
    out.mkdir()
    (out / name).write_text("mine")
    rc = cli.main(["study", "-o", str(out), "--quick", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and repr(str(out / name)) in err and "in the way" in err, err
    assert sorted(os.listdir(out)) == [name]
    assert (out / name).read_text() == "mine"


def test_compare_refuses_a_folder_where_its_table_goes_before_rendering(tmp_path, capsys):
    """``rcq compare absorb -o cmp --quick --res 8`` where ``cmp/compare.csv`` is a folder.

    Before: the agreement check and the speed rows all rendered (5.4 s at --res 24 --quick, minutes at the
    default 48), then ``cannot write 'cmp/compare.csv': a folder of that name is in the way``. Now the same line
    comes before anything is rendered: nothing on stdout (no ``agreement:`` line)."""
    out = tmp_path / "cmp"
    (out / "compare.csv").mkdir(parents=True)
    rc = cli.main(["compare", "absorb", "-o", str(out), "--quick", "--res", "8"])
    cap = capsys.readouterr()
    assert rc == 2 and "compare.csv" in cap.err and "in the way" in cap.err, cap.err
    assert "agreement" not in cap.out, cap.out
    assert sorted(os.listdir(out)) == ["compare.csv"]
