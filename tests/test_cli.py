"""seamsim.cli: every subcommand through main([...]); assemble's argument checks, progress bar, broken pipes."""

from __future__ import annotations

import json

import numpy as np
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


@pytest.mark.parametrize("flags, words", [
    (["--out", "x.stl"], "unsupported format '.stl'; use one of .glb, .obj, .ply"),
    (["--out", "result"], "unsupported format '(no suffix)'"),
    (["--out", "missing-folder/x.glb"], "the folder missing-folder does not exist"),
    (["--out", "."], "is a folder"),
    (["--metrics", "missing-folder/m.json"], "the folder missing-folder does not exist"),
    (["--body", "no-such-body.obj"], "--body no-such-body.obj: no such mesh file"),
])
def test_assemble_refuses_bad_outputs_before_building(tmp_path, monkeypatch, capsys, flags, words):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["assemble", "tube", *flags]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err and "built" not in err  # refused before the build


@pytest.mark.parametrize("flags, words", [
    (["--cell-cm", "0"], "argument --cell-cm: 0 is outside"),
    (["--cell-cm", "-1"], "argument --cell-cm: -1 is outside"),
    (["--dt", "0"], "argument --dt: 0 is outside (0, 0.01] s"),
    (["--dt=-1e-5"], "argument --dt: -1e-05 is outside"),
    (["--dt", "1"], "argument --dt: 1 is outside (0, 0.01] s"),
    (["--dt", "nan"], "argument --dt"),
    (["--wall-cap", "0"], "argument --wall-cap-s: 0 is outside"),  # --wall-cap: argparse's unique prefix
    (["--seed", "-3"], "argument --seed: -3 is outside"),
])
def test_assemble_refuses_bad_numbers_before_building(capsys, flags, words):
    with pytest.raises(SystemExit) as e:
        cli.main(["assemble", "tube", *flags])
    err = capsys.readouterr().err
    assert e.value.code == 2 and words in err and "Traceback" not in err and "built" not in err


def test_assemble_reports_every_bad_output_at_once(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["assemble", "tube", "--out", "x.stl", "--metrics", "nope/m.json", "--body", "x.obj"]) == 2
    assert capsys.readouterr().err.count("error: ") == 3


def test_assemble_writes_results_and_the_bar_ends_at_100(tmp_path, capsys):
    f = _write(tmp_path, two_rects(10, 10, 2.0))
    out, metrics = tmp_path / "r.glb", tmp_path / "m.json"
    assert cli.main(["assemble", f, "--body", "none", "--out", str(out), "--metrics", str(metrics),
                     "--wall-cap", "300"]) == 0
    cap = capsys.readouterr()
    assert out.read_bytes()[:4] == b"glTF" and json.loads(metrics.read_text())["steps"] > 0
    lines = cap.err.strip().splitlines()
    assert "built" in lines[0] and "in free space" in lines[0]
    assert lines[-1].startswith("[" + "#" * cli.ProgressBar.WIDTH + "] 100 % done") and "stopped: " in lines[-1]
    assert f"wrote {out}" in cap.out


def test_progress_bar_says_what_each_stage_waits_for():
    import io

    from engine.simulate import Progress, SimOptions
    stream = io.StringIO()
    bar = cli.ProgressBar(SimOptions(sew_time_max=1.0, drape_time_max=6.0), stream)
    x = np.zeros((1, 3))
    bar(Progress(stage="sew", t=0.1, steps=100, steps_per_s=1e3, seam_gap_max_mm=5.0, max_speed=0.1, fraction=0.03, x=x))
    bar(Progress(stage="drape", t=2.0, steps=900, steps_per_s=1e3, seam_gap_max_mm=0.1, max_speed=0.1, fraction=0.43,
                 x=x))
    bar.done({"sim_time_s": 2.5, "steps": 1000, "wall_s": 1.0, "seam_gap_max_mm": 0.1, "stop_reason": "equilibrium"})
    sew, drape, done = stream.getvalue().splitlines()
    assert "sewing until every seam pair welds (at most 1 s)" in sew and "  3 % sew" in sew
    assert "draping until the garment is at rest (at most 6 s)" in drape and " 43 % drape" in drape
    assert " 100 % done" in done and "stopped: equilibrium" in done


def test_broken_pipe_ends_quietly():
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "seamsim", "fabrics"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first line is written (`| head -0`): EPIPE for sure
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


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
    # each of the two stages ends at the first chunk (16 steps) boundary past its time
    assert 0.03 <= m["sim_time_s"] + 1e-9 and m["sim_time_s"] < 0.03 + 2 * 16 * m["dt"]
    with pytest.raises(SystemExit):
        cli.main(["assemble", str(f), "--body", "none", "--weld-tol", "-1"])
    assert "argument --weld-tol: -1 is outside (0, 0.1] m" in capsys.readouterr().err
