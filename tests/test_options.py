"""engine.options: one declaration per option gives the dataclasses, their checks, the CLI flags
and the REST model, all agreeing."""

from __future__ import annotations

import argparse
import dataclasses
import re
from typing import Optional

import pytest
from pydantic import ValidationError

from engine import options as O
from engine.options import AssembleOptions, SimOptions


def test_every_option_is_declared_once_with_help_type_and_group():
    sim = {f.name for f in dataclasses.fields(SimOptions)}
    asm = {f.name for f in dataclasses.fields(AssembleOptions)} - {"sim"}
    assert sim | asm == set(O.SPECS) and not sim & asm
    for d in O.describe():
        assert d["help"] and d["type"] in ("bool", "int", "float", "str"), d
        assert d["group"] in {"assembly", "integration", "staging", "seams", "contact", "equilibrium", "run"}
        if d["default"] is None:
            assert d["optional"] and d["none"], d  # what None means is said
        if d["lo"] is not None and d["default"] is not None:
            O.check(d["name"], d["default"])  # every default is inside its own bounds


@pytest.mark.parametrize("name, ok, bad", [
    ("dt", [1e-5, 0.01, None], [0.0, -1e-4, 0.02]),  # (0, 0.01], None: automatic
    ("mass_scaling", [0.0, 1.0], [-0.1, 1.5]),  # [0, 1]
    ("chunk", [1, 64], [0, 2.5]),  # an integer >= 1
    ("eq_time", [0.0, 1e9], [-1.0, float("nan")]),  # >= 0, finite
    ("join", ["bonding", "naive"], ["glue"]),
    ("air_drag", [True, False], [1]),
])
def test_bounds_are_checked_when_options_are_made(name, ok, bad):
    make = (lambda v: AssembleOptions(**{name: v})) if O.SPECS[name][0] is O.Assembly else \
        (lambda v: SimOptions(**{name: v}))
    for v in ok:
        assert getattr(make(v), name) == v
    for v in bad:
        with pytest.raises(ValueError, match=f"option {name}: "):
            make(v)


def test_bounds_text_and_help_carry_unit_interval_and_default():
    assert O.bounds_text("dt") == "(0, 0.01] s"
    assert O.bounds_text("eq_time") == ">= 0 s"
    assert O.help_text("sew_damping") == ("mass-proportional damping while sewing (the paper's C = c m) "
                                          "([0, 1000] 1/s; default 6 1/s)")
    assert "default: automatic" in O.help_text("dt")
    with pytest.raises(ValueError, match=r"option dt: 0.02 is outside \(0, 0.01\] s"):
        O.check("dt", 0.02)


def _parser():
    p = argparse.ArgumentParser(prog="t", exit_on_error=False)
    O.add_cli_flags(p)
    return p


def test_cli_flags_round_trip_and_keep_defaults():
    args = _parser().parse_args(["--dt", "1e-4", "--no-self-collision", "--join", "naive", "--seed", "3",
                                 "--sew-stall-time", "0.15", "--chunk", "32"])
    opt = O.options_from_args(args)
    assert (opt.join, opt.seed) == ("naive", 3)
    assert (opt.sim.dt, opt.sim.self_collision, opt.sim.sew_stall_time, opt.sim.chunk) == (1e-4, False, 0.15, 32)
    rest = dataclasses.replace(opt.sim, dt=None, self_collision=True, sew_stall_time=None, chunk=64)
    assert rest == SimOptions()  # everything not given is the default
    assert O.options_from_args(_parser().parse_args([])) == AssembleOptions()


def test_cli_flag_out_of_bounds_names_the_bounds(capsys):
    p = argparse.ArgumentParser(prog="t")
    O.add_cli_flags(p)
    with pytest.raises(SystemExit):
        p.parse_args(["--dt", "0.5"])
    assert "argument --dt: 0.5 is outside (0, 0.01] s" in capsys.readouterr().err
    text = p.format_help()
    assert "staging options:" in text and "--sew-damping FLOAT" in text and "[0, 1000] 1/s" in text


def test_rest_model_validates_with_the_same_bounds_and_defaults():
    M = O.rest_model("Job")
    m = M(dt=1e-4, join="naive", friction=None)
    assert O.options_from_flat(m.model_dump(exclude_unset=True)) == AssembleOptions(join="naive",
                                                                                   sim=SimOptions(dt=1e-4))
    assert M().model_dump() == {**dataclasses.asdict(SimOptions()),
                                **{k: v for k, v in dataclasses.asdict(AssembleOptions()).items() if k != "sim"}}
    for bad, msg in (({"dt": 0}, "greater than 0"), ({"mass_scaling": 2}, "less than or equal to 1"),
                     ({"join": "glue"}, "'bonding' or 'naive'"), ({"nope": 1}, "Extra inputs")):
        with pytest.raises(ValidationError, match=msg):
            M(**bad)
    schema = M.model_json_schema()["properties"]["sew_damping"]
    assert schema["minimum"] == 0 and schema["maximum"] == 1000 and schema["unit"] == "1/s"
    assert schema["group"] == "staging" and "1/s" in schema["description"]
    only = O.rest_model("Small", include={"seed", "drape_time_max"})
    assert set(only.model_fields) == {"seed", "drape_time_max"}


def test_rest_model_as_a_service_uses_it():
    """A service keeps some options to itself (the body path, the particle cap) and adds its own fields."""
    from pydantic import Field
    Job = O.rest_model("Job", exclude={"body", "max_particles"}, caps={"sew_time_max": 60.0},
                       name=(Optional[str], Field(None, max_length=120, description="display name")))
    assert "body" not in Job.model_fields and "name" in Job.model_fields and "sew_damping" in Job.model_fields
    job = Job(name="x", seed=2, sew_time_max=0.5)
    values = job.model_dump(exclude_unset=True, exclude={"name"})
    opt = O.options_from_flat({**values, "body": "none"})
    assert (opt.body, opt.seed, opt.sim.sew_time_max) == ("none", 2, 0.5)
    with pytest.raises(ValidationError, match="Extra inputs"):
        Job(body="/etc/passwd")
    with pytest.raises(ValidationError, match="less than or equal to 60"):
        Job(sew_time_max=61.0)  # the service's cap (the engine allows up to 3600 s)
    assert "at most 60 here" in Job.model_fields["sew_time_max"].description


def test_unknown_option_is_refused():
    with pytest.raises(ValueError, match="unknown option"):
        O.options_from_flat({"sew_dampin": 1.0})


def test_parse_setting_reads_the_fields_type_and_bounds():
    """The tools' --set KEY=VALUE: typed by the option (bool words, int, float, Optional none), bounds
    checked, and a clear error for a missing '=', an unknown or an Assembly option, a bad value."""
    assert O.parse_setting("seam_line_push=0.25") == ("seam_line_push", 0.25)
    assert O.parse_setting("seam-line-push-slack=0.005") == ("seam_line_push_slack", 0.005)
    assert O.parse_setting("projection_iters=3") == ("projection_iters", 3)
    assert O.parse_setting("air_drag=off") == ("air_drag", False)
    assert O.parse_setting("skin_drape=none") == ("skin_drape", None)
    assert O.parse_setting("step_bound=gershgorin") == ("step_bound", "gershgorin")
    for text, msg in [("seam_line_push", "expected KEY=VALUE"), ("seam_line_psh=1", "unknown simulation option"),
                      ("seed=3", "unknown simulation option"), ("projection_iters=2.5", "is an integer"),
                      ("air_drag=maybe", "is true or false"), ("seam_line_push=-1", "outside [0, 10]"),
                      ("step_bound=exact", "is not one of lanczos, gershgorin")]:
        with pytest.raises(ValueError, match=re.escape(msg)):
            O.parse_setting(text)
    assert O.parse_setting("seed=3", sim_only=False) == ("seed", 3)
