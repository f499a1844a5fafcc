"""seamsim.cli: `seamsim validate`, `patterns`, `fabrics`, `discretize`, `assemble` through main([...])."""

from __future__ import annotations

import json

import pytest

from conftest import PATTERNS_DIR, pattern, rect, seam, side, two_rects
from seamsim import cli

BUNDLED = sorted(PATTERNS_DIR.glob("*.json"))


def _write(tmp_path, data, name="p.json") -> str:
    f = tmp_path / name
    f.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(f)


def test_validate_valid_file_returns_0(tmp_path, capsys):
    f = _write(tmp_path, two_rects())
    assert cli.main(["validate", f]) == 0
    out = capsys.readouterr().out
    assert "valid" in out and "piece 'front'" in out and "seam 'side'" in out


def test_validate_broken_file_prints_every_problem_and_returns_2(tmp_path, capsys):
    d = pattern([{"name": "bowtie", "outline": [[0, 0], [10, 10], [10, 0], [0, 10]]},
                 {"name": "dup", "outline": [[0, 0], [10, 0], [10, 0], [10, 10], [0, 10]]},
                 rect("ok"), rect("silk", fabric="silkk")],
                [seam("ghost seam", side("ok", 0, 1), side("ghost", 0, 1)),
                 seam("empty", side("ok", 2, 2), side("silk", 1, 2))])
    f = _write(tmp_path, d)
    assert cli.main(["validate", f]) == 2
    cap = capsys.readouterr()
    text = cap.out + cap.err
    for w in ("piece 'bowtie' outline", "self-intersecting", "piece 'dup' outline vertex 2", "duplicates vertex 1",
              "piece 'silk' fabric", "'silkk'", "seam 'ghost seam' side b", "'ghost'", "seam 'empty' side a",
              "zero-length"):
        assert w in text, (w, text)
    problem_lines = [ln for ln in text.splitlines() if ln.startswith("error:")]
    assert len(problem_lines) == 5, problem_lines  # one line per problem
    assert "5 error(s)" in text


def test_validate_broken_json_returns_2(tmp_path, capsys):
    f = _write(tmp_path, '{"units": "cm", "pieces": [}')
    assert cli.main(["validate", f]) == 2
    err = capsys.readouterr().err
    assert "JSON" in err and "line 1" in err


def test_validate_missing_file_returns_2(tmp_path, capsys):
    assert cli.main(["validate", str(tmp_path / "nope.json")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_validate_directory_returns_2(tmp_path, capsys):
    assert cli.main(["validate", str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_validate_warning_still_valid(tmp_path, capsys):
    d = pattern([rect("a", 40, 70), rect("b", 40, 70)], [seam("gather", side("a", 1, 2), side("b", 0, 1))])
    assert cli.main(["validate", _write(tmp_path, d)]) == 0
    out = capsys.readouterr().out
    assert "warning: seam 'gather'" in out and "valid" in out


def test_validate_max_particles(tmp_path, capsys):
    f = _write(tmp_path, two_rects())
    assert cli.main(["validate", f, "--max-particles", "1000"]) == 2
    assert "cap of 1,000" in capsys.readouterr().err


@pytest.mark.parametrize("path", BUNDLED, ids=[p.stem for p in BUNDLED])
def test_validate_bundled_by_name(path, capsys):
    assert cli.main(["validate", path.stem]) == 0
    assert "valid" in capsys.readouterr().out


def test_patterns_lists_bundled(capsys):
    assert cli.main(["patterns"]) == 0
    out = capsys.readouterr().out
    for p in BUNDLED:
        assert p.stem in out
    assert "INVALID" not in out


def test_fabrics(capsys):
    assert cli.main(["fabrics"]) == 0
    out = capsys.readouterr().out
    assert "cotton" in out and "11oz-black-denim" in out and "Wang" in out


def test_discretize(tmp_path, capsys):
    f = _write(tmp_path, two_rects(20, 30))
    assert cli.main(["discretize", f, "--cell-cm", "2"]) == 0
    out = capsys.readouterr().out
    assert "N_s = 16" in out and "bonding join" in out  # 30 cm at 2 cm: 15 intervals
    assert cli.main(["discretize", f, "--join", "naive"]) == 0
    assert "naive join" in capsys.readouterr().out


def test_discretize_broken_returns_2(tmp_path, capsys):
    d = two_rects()
    del d["units"]
    assert cli.main(["discretize", _write(tmp_path, d)]) == 2
    assert "units" in capsys.readouterr().err


def test_bad_subcommand_exits():
    with pytest.raises(SystemExit):
        cli.main(["frobnicate"])


def test_assemble_takes_every_declared_option(tmp_path, capsys):
    """`seamsim assemble` reads its flags from engine.options: a flag changes the run, a bad value
    is refused before anything runs, naming the option's bounds."""
    from engine.simulate import WARM_PATTERN
    f = tmp_path / "p.json"
    f.write_text(json.dumps(WARM_PATTERN))
    out = tmp_path / "m.json"
    assert cli.main(["assemble", str(f), "--body", "none", "--quiet", "--metrics", str(out), "--sew-time-max", "0.02",
                     "--drape-time-max", "0.01", "--drape-time-min", "0", "--no-self-collision", "--chunk", "16"]) == 0
    m = json.loads(out.read_text())
    assert m["steps"] % 16 == 0 and "self_collision" not in m["passes"]
    assert m["sim_time_s"] == pytest.approx(0.03, abs=m["dt"] * 16)
    with pytest.raises(SystemExit):
        cli.main(["assemble", str(f), "--body", "none", "--weld-tol", "-1"])
    assert "argument --weld-tol: -1 is outside (0, 0.1] m" in capsys.readouterr().err
