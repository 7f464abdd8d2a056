"""Every option reachbench reads from a run folder's ``orig_opt.pickle`` is type-checked
(issue 26): a string where DeepReach writes a number or a flag is refused in one line
naming the option, its value and the type expected, exit 2, nothing written."""

import pytest

from reachbench.cli import main
from test_run_folders import FAST, make_run


@pytest.mark.parametrize("option,value,expected", [
    ("num_hl", "3", "a non-negative integer"),  # was a TypeError traceback
    ("num_nl", "512", "a non-negative integer"),  # was "the options say num_nl=512"
    ("diff_model", "False", "True or False"),  # was taken as true
    ("velocity", "0.6", "a finite number"),  # was "drop --set velocity=0.6", no --set given
    ("tMax", "1.0", "a finite number"),
    ("set_mode", 1, "a string"),
    ("model", ["sine", 3], "a string or a list of strings"),
    ("angle_alpha_factor", True, "a finite number"),
])
def test_an_option_of_the_wrong_type_is_named_with_the_type_expected(tmp_path, capsys, option,
                                                                     value, expected):
    run = make_run(tmp_path / "run", {option: value})
    code = main(["verify", str(run), "--out", str(tmp_path / "out"),
                 "--results", str(tmp_path / "results"), *FAST])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"option {option}={value!r}" in err and expected in err, err
    assert not (tmp_path / "out").exists()
