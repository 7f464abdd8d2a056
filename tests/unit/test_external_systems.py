"""Systems from outside the package: a file, a module, an installed entry point.

Each runs end to end through the CLI in-process on a tiny grid; its spec survives into
the run folder (``report`` and ``check`` re-read it); bad specs are one line, exit 2,
nothing written; the cache key follows the file's contents.
"""

import json
import re
import shutil
import sys
import textwrap
from pathlib import Path

import pytest

from reachbench.cli import main
from reachbench.core.errors import UsageError
from reachbench.core.hashing import system_source_hash
from reachbench.core.systems import make_system, system_spec
from reachbench.core.systems import external

EXAMPLE = (Path(__file__).resolve().parents[2] / "reports" / "examples" / "user_system"
           / "my_system.py")
#: The smallest run that still scores rollouts (seconds).
TINY = ["--solvers", "grid", "--grid", "21", "--times", "3", "--rollout-samples", "40",
        "--rollout-rounds", "0", "--reference-check", "off", "--rollout-box", "1"]

TINY_SYSTEM = '''
from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems import Box, ControlAffineSystem, param


@dataclass(frozen=True)
class TinyWall(ControlAffineSystem):
    """x' = u + d on a line, keep off |x| <= r."""
    name: ClassVar[str] = "tiny_wall"
    description: ClassVar[str] = "1-D wall (a test package)"
    axis_names: ClassVar[tuple] = ("x",)
    mode: ClassVar[str] = "avoid"

    u_max: float = param(0.5, "control bound")
    d_max: float = param(1.0, "disturbance bound")
    radius: float = param(0.25, "wall half-width")
    horizon: float = param(0.5, "time horizon T")

    @property
    def domain(self):
        return Box((-1.0,), (1.0,))

    @property
    def control_box(self):
        return Box((-self.u_max,), (self.u_max,))

    @property
    def disturbance_box(self):
        return Box((-self.d_max,), (self.d_max,))

    def drift(self, x, xp):
        return (0.0,)

    def control_matrix(self, x, xp):
        return ((1.0,),)

    def disturbance_matrix(self, x, xp):
        return ((1.0,),)

    def target(self, x, xp):
        return xp.abs(x[0]) - self.radius
'''


def _run(tmp_path, spec, *extra, name="run"):
    out = tmp_path / name
    rc = main(["-q", "run", spec, *TINY, "--out", str(out), "--results",
               str(tmp_path / "results"), *extra])
    return rc, out


def _metric(out, metric, solver="grid"):
    import pandas as pd

    frame = pd.read_csv(out / "metrics.csv")
    rows = frame[(frame.metric == metric) & (frame.solver == solver)]
    return float(rows.value.iloc[0])


def test_a_file_system_runs_end_to_end_and_its_folder_is_re_read(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(EXAMPLE.parent)  # a relative spec, as a user types it
    rc, out = _run(tmp_path, "my_system.py:DoubleIntegrator", "--set", "u_max=0.8")
    assert rc == 0, capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["system"]["name"] == "double_integrator_wall"
    assert manifest["system"]["parameters"]["u_max"] == 0.8
    assert manifest["system"]["spec"] == f"{EXAMPLE}:DoubleIntegrator"  # absolute
    assert 0 < _metric(out, "brt_volume_fraction") < 1
    # the spec re-creates the system from anywhere
    monkeypatch.chdir(tmp_path)
    again = make_system(manifest["system"]["spec"], manifest["system"]["parameters"])
    assert again.parameters() == manifest["system"]["parameters"]
    assert system_spec(again) == manifest["system"]["spec"]
    # report and check read the folder without the system
    assert main(["report", str(out)]) == 0
    baseline = tmp_path / "baseline.csv"
    assert main(["check", str(out), "--baseline", str(baseline), "--update"]) == 0
    assert main(["check", str(out), "--baseline", str(baseline)]) == 0


def test_the_same_outside_system_is_reused_from_the_cache(tmp_path, capsys):
    spec = f"{EXAMPLE}:DoubleIntegrator"
    rc, first = _run(tmp_path, spec, "--rollout-samples", "0", name="a")
    assert rc == 0
    rc, second = _run(tmp_path, spec, "--rollout-samples", "0", name="b")
    assert rc == 0
    assert _metric(first, "cache_hit") == 0 and _metric(second, "cache_hit") == 1


def test_the_cache_key_follows_the_file_contents(tmp_path):
    def load(folder, text):
        folder.mkdir()
        path = folder / "my_system.py"
        path.write_text(text)
        return make_system(f"{path}:DoubleIntegrator")

    source = EXAMPLE.read_text()
    a = load(tmp_path / "a", source)
    b = load(tmp_path / "b", source)  # same contents elsewhere: same key
    c = load(tmp_path / "c", source.replace('param(0.3, "force', 'param(0.3,  "force'))
    assert system_source_hash(a) == system_source_hash(b) != system_source_hash(c)
    assert system_source_hash(a) != system_source_hash(make_system("integrator2d"))


def test_a_module_spec_and_set(tmp_path, monkeypatch):
    pkg = tmp_path / "userpkg_rb_mod"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "walls.py").write_text(textwrap.dedent(TINY_SYSTEM))
    monkeypatch.syspath_prepend(str(tmp_path))
    system = make_system("userpkg_rb_mod.walls:TinyWall", {"u_max": "0.75"})
    assert system.u_max == 0.75 and system_spec(system) == "userpkg_rb_mod.walls:TinyWall"
    with pytest.raises(UsageError, match="unknown parameter 'speed'.*valid: u_max"):
        make_system("userpkg_rb_mod.walls:TinyWall", {"speed": "1"})
    with pytest.raises(UsageError, match="u_max takes a float"):
        make_system("userpkg_rb_mod.walls:TinyWall", {"u_max": "fast"})


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """A tiny distribution declaring a ``reachbench.systems`` entry point, on sys.path."""
    site = tmp_path / "site"
    pkg = site / "rbtestpkg_walls"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "systems.py").write_text(textwrap.dedent(TINY_SYSTEM))
    info = site / "rbtestpkg_walls-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rbtestpkg-walls\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[reachbench.systems]\ntinywall = rbtestpkg_walls.systems:TinyWall\n")
    monkeypatch.syspath_prepend(str(site))
    yield site
    for name in [m for m in sys.modules if m.startswith("rbtestpkg_walls")]:
        del sys.modules[name]


def test_an_entry_point_is_listed_without_import_and_runs(installed, tmp_path, capsys):
    assert main(["list", "systems"]) == 0
    listing = capsys.readouterr().out
    assert "tinywall: from rbtestpkg-walls, entry point rbtestpkg_walls.systems:TinyWall" in listing
    assert "rbtestpkg_walls.systems" not in sys.modules  # listing imported nothing
    rc, out = _run(tmp_path, "tinywall", "--set", "d_max=0.25")
    assert rc == 0, capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["system"]["name"] == "tiny_wall"
    assert manifest["system"]["spec"] == "tinywall"
    # the disturbance is slower than the control: only the wall itself is in the BRT
    assert _metric(out, "brt_volume_fraction") == pytest.approx(0.25, abs=0.06)


BAD = {
    "syntax.py": ("def broken(:\n", "Broken", "importing .*syntax.py failed: SyntaxError"),
    "raises.py": ("raise RuntimeError('no licence server')\n", "X",
                  "importing .*raises.py failed: RuntimeError: no licence server"),
    "empty.py": ("VALUE = 3\n", "MySystem", "defines no 'MySystem'"),
    "plain.py": ("class MySystem:\n    pass\n", "MySystem", "is not a subclass of"),
    "mutable.py": ("from dataclasses import dataclass\n"
                   "from reachbench.core.systems import ControlAffineSystem\n"
                   "@dataclass\nclass MySystem(ControlAffineSystem):\n    pass\n",
                   "MySystem", "must be a frozen dataclass"),
    "notsys.py": ("class Helper:\n    pass\n", "Nope", "defines no 'Nope'; its classes: Helper$"),
    "abstract.py": ("from dataclasses import dataclass\n"
                    "from reachbench.core.systems import ControlAffineSystem\n"
                    "@dataclass(frozen=True)\nclass MySystem(ControlAffineSystem):\n"
                    "    name = 'x'\n    axis_names = ('a',)\n",
                    "MySystem", "leaves abstract methods unimplemented: .*drift"),
}


@pytest.mark.parametrize("case", sorted(BAD) + ["missing", "module"])
def test_a_bad_spec_is_one_line_exit_2_nothing_written(tmp_path, capsys, case):
    if case == "missing":
        spec, pattern = f"{tmp_path}/nope.py:MySystem", "no such file"
    elif case == "module":
        spec, pattern = "no_such_pkg_rb.mod:MySystem", "no module named 'no_such_pkg_rb'"
    else:
        text, cls, pattern = BAD[case]
        (tmp_path / case).write_text(text)
        spec = f"{tmp_path / case}:{cls}"
    rc, out = _run(tmp_path, spec)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1
    assert re.search(pattern, err), err
    assert not out.exists() and not (tmp_path / "results").exists()


#: A valid system whose construction raises (issue 26): the error the user's code raised.
RAISING = {
    "runtime": ("raise RuntimeError('licence expired')", "RuntimeError: licence expired"),
    "value": ("raise ValueError('radius too large')", "ValueError: radius too large"),
    "key": ("{}['missing']", "KeyError: 'missing'"),
}


@pytest.mark.parametrize("command", ["run", "check-system"])
@pytest.mark.parametrize("case", sorted(RAISING))
def test_a_system_whose_constructor_raises_is_one_line_exit_2(tmp_path, capsys, command, case):
    body, words = RAISING[case]
    path = tmp_path / "bad.py"
    path.write_text(TINY_SYSTEM + textwrap.dedent(f'''

        @dataclass(frozen=True)
        class Bad(TinyWall):
            def __post_init__(self):
                {body}
        '''))
    if command == "run":
        rc, out = _run(tmp_path, f"{path}:Bad")
        assert not out.exists() and not (tmp_path / "results").exists()
    else:
        rc = main(["check-system", f"{path}:Bad"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert "building Bad failed" in err and words in err and "--set" not in err, err


def test_unknown_name_mentions_the_ways_to_give_a_system():
    with pytest.raises(UsageError, match="FILE.py:CLASS or MODULE:CLASS"):
        make_system("air3e")


def test_a_native_model_of_an_outside_system_reloads(tmp_path):
    """config.json keeps the spec: neural.load_native re-creates the system from it."""
    from neural import ModelSpec, ValueModel, load_native
    from neural.io.checkpoint import save_model
    from neural.training.trainer import model_config

    copy = tmp_path / "mine.py"
    shutil.copyfile(EXAMPLE, copy)
    system = make_system(f"{copy}:DoubleIntegrator", {"d_max": "0.1"})
    model = ValueModel(system, "brt", ModelSpec(width=8, depth=1))
    save_model(tmp_path / "m", model, model_config(model))
    loaded = load_native(tmp_path / "m" / "model.pt")
    assert type(loaded.system) is type(system) and loaded.system.d_max == 0.1


def test_specs_of_builtins_are_their_names():
    assert system_spec(make_system("air3d")) == "air3d"
    assert external.spec_of(int) is None
