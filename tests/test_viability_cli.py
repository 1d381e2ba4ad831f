"""``ptzcbf-bench viability``: the share, the key, the JSON and the slice; errors are one line, exit 2."""

from __future__ import annotations

import json

import pytest

from ptzcbf_bench.cli import main


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_viability_writes_json_and_slice_and_reuses_the_cache(tmp_path, cache, capsys):
    out = tmp_path / "out"
    argv = ["viability", "--scenario", "acc_seed_4_2", "--grid", "21,6,41", "--out", str(out)]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "of S_s is viable" in first and "cache key:" in first and "computed in" in first
    assert "closed-form envelope: agrees on" in first
    record = json.loads((out / "viability.json").read_text())
    assert record["grid"] == [21, 6, 41]
    assert 0.8 < record["share_of_safe_set"]["viable"] < 0.92
    assert record["envelope"]["agree"] >= 0.99 and record["envelope"]["disagree_outside_band"] == 0
    assert (out / record["slices"][0]["file"]).stat().st_size > 10_000
    assert record["slices"][0]["axes"] == ["v_f", "D"] and record["slices"][0]["at"] == {"v_l": 10.0}
    assert main([*argv, "--slice", "v_l,D", "--at", "v_f=25"]) == 0
    second = capsys.readouterr().out
    assert "from the cache" in second and record["key"] in second
    assert (out / "slice_v_l_D.png").exists()


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--box", "D=5"], "expected NAME=LO:HI"),
        (["--box", "speed=0:1"], "not a state"),
        (["--grid", "3,3,3"], "at least 5 nodes"),
        (["--grid", "9,9"], "expected 3 sizes"),
        (["--slice", "v_f,v_f"], "two different states"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(tmp_path, cache, capsys, extra, words):
    argv = ["viability", "--scenario", "acc_seed_4_2", "--grid", "9,5,9", *extra, "--out", str(tmp_path / "o")]
    if extra[0] == "--grid":
        argv = ["viability", "--scenario", "acc_seed_4_2", *extra, "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1


def test_a_warm_rerun_copies_its_figure_and_imports_no_jax_matplotlib_or_verifier(tmp_path, cache):
    """The second process finds the kernel, the envelope's agreement and the figure (keyed by its content) in the
    cache: the PNG is the same file, and neither jax, matplotlib, Hypothesis nor the verifier is imported."""
    import os
    import subprocess
    import sys

    code = (
        "import sys, json\nfrom ptzcbf_bench.cli import main\n"
        "assert main(['viability', '--scenario', 'acc_seed_4_2', '--grid', '21,6,41', '--out', sys.argv[1]]) == 0\n"
        "heavy = ('jax', 'matplotlib', 'hypothesis', 'ptzcbf_bench.verify', 'scipy.optimize')\n"
        "print(json.dumps([m for m in heavy if m in sys.modules]), file=sys.stderr)\n"
    )
    env = {**os.environ, "PTZCBF_BENCH_VIABILITY_DIR": str(cache)}

    def run(out):
        proc = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, env=env)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stderr.strip().splitlines()[-1])

    cold = run(tmp_path / "a")
    assert "jax" in cold and "matplotlib" in cold  # computed and drawn
    assert run(tmp_path / "b") == []
    png = "slice_v_f_D.png"
    assert (tmp_path / "a" / png).read_bytes() == (tmp_path / "b" / png).read_bytes()
    assert len(list((cache / "figures").glob("*.png"))) == 1


def test_the_figure_cache_follows_the_content(tmp_path, cache):
    """Another overlay or another fixed value is another figure; the same content is the cached file."""
    import numpy as np

    from ptzcbf_bench.model.registry import registry
    from ptzcbf_bench.viability import ViabilitySettings, kernel_for_case
    from ptzcbf_bench.viability.slices import write_slice

    case = registry().scenario("acc_seed_4_2").cases()[0]
    kernel = kernel_for_case(case, ViabilitySettings(grid=(9, 5, 9), horizon=2.0))
    figures = cache / "figures"
    write_slice(kernel, case, (0, 2), {"v_l": 10.0}, tmp_path / "a.png", resolution=41)
    write_slice(kernel, case, (0, 2), {"v_l": 10.0}, tmp_path / "b.png", resolution=41)
    assert len(list(figures.glob("*.png"))) == 1
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    write_slice(kernel, case, (0, 2), {"v_l": 20.0}, tmp_path / "c.png", resolution=41)
    pts = {"m: unsafe starts": np.array([[20.0, 10.0, 100.0]])}
    write_slice(kernel, case, (0, 2), {"v_l": 10.0}, tmp_path / "d.png", points=pts, resolution=41)
    assert len(list(figures.glob("*.png"))) == 3
    assert (tmp_path / "d.png").read_bytes() != (tmp_path / "a.png").read_bytes()


def test_a_system_of_five_states_is_refused_naming_the_limit(tmp_path, cache, capsys, monkeypatch):
    """A user's scenario (``module:obj``) on a 5-state system: one line on stderr naming MAX_STATES, exit 2."""
    (tmp_path / "five_states.py").write_text(
        "import numpy as np\n"
        "from ptzcbf_bench.model.scenario import Scenario\n"
        "from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec\n"
        "from ptzcbf_bench.model.system import ControlAffineSystem\n"
        "class Five(ControlAffineSystem):\n"
        "    name = 'five'\n"
        "    state_names = ('a', 'b', 'c', 'd', 'e')\n"
        "    input_names = ('u',)\n"
        "    def f(self, x):\n"
        "        return np.zeros(np.shape(x))\n"
        "    def g(self, x):\n"
        "        return np.ones((*np.shape(x), 1))\n"
        "def _factory(p):\n"
        "    h = SetFunction('h', lambda x: x[..., 0] - 1.0, lambda x: np.eye(5)[0] + 0 * x)\n"
        "    spec = Spec(h, h, InputSet.box([-1.0], [1.0]), 1.0)\n"
        "    return {'system': Five(), 'spec': spec, 'x0': np.zeros(5)}\n"
        "five = Scenario(name='five', description='five states', system='five', defaults={'dt': 0.1, 'horizon': 1.0},"
        " factory=_factory)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert main(["viability", "--scenario", "five_states:five", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "has 5 states" in err and "limited to 4 states (MAX_STATES)" in err
