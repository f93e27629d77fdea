"""Every command kind through the real ehsd, from Python and from the Rust ehs-ctl: the same
session of commands (the one of docs/telemetry.md, "ehs-ctl") run twice on one daemon, once
with ehsd_client and once with `ehs-ctl --json`, gets the same answers — applied or refused,
with the daemon's same message and the same state after each."""

import time

import pytest

from conftest import Daemon
from ehsd_client import Axis, CommandRejected


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cmd")
    profile = tmp / "p.csv"
    profile.write_text("t,position\n0,0\n2,0.005\n4,0\n")
    ref = tmp / "ref.toml"
    ref.write_text('[reference]\nkind = "profile"\npath = "p.csv"\nblend_s = 0.5\n')
    d = Daemon(tmp / "d")
    # (ehs-ctl arguments, Axis.command arguments, keywords, applied?)
    steps = [
        (["status"], ("status",), {}, True),
        (["hold"], ("hold",), {}, True),
        (["release"], ("release",), {}, True),
        (["controller", "pi"], ("controller pi",), {}, True),
        (["controller", "pi"], ("controller pi",), {}, False),
        (["gains", "pi", "--set", "kp_per_s=120"], ("gains pi",), {"gains": {"kp_per_s": 120}}, True),
        (["gains", "ppc", "--set", "k1=-5"], ("gains ppc",), {"gains": {"k1": -5}}, False),
        (["gains", "ppc", "--set", "k1=100"], ("gains ppc",), {"gains": {"k1": 100}}, True),
        (["gains", "ppc", "--set", "kk1=1"], ("gains ppc",), {"gains": {"kk1": 1}}, False),
        (
            ["reference", "--kind", "sine", "--amplitude-m", "0.01", "--frequency-hz", "0.5"],
            ("reference",),
            {"reference": {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 0.5}},
            True,
        ),
        (
            ["reference", "--kind", "sine", "--amplitude-m", "0.01"],
            ("reference",),
            {"reference": {"kind": "sine", "amplitude_m": 0.01}},
            False,
        ),
        (["reference", "--file", str(ref)], ("reference",), {"reference": ref}, True),
        (
            ["reference", "--csv", str(profile), "--blend-s", "0.5"],
            (),
            {"reference": {"kind": "profile", "path": str(profile), "blend_s": 0.5}},
            True,
        ),
        (["interlock"], ("interlock",), {}, True),
        (["enable"], ("enable",), {}, False),
        (["reset"], ("reset",), {}, True),
        (["disable"], ("disable",), {}, True),
        (["enable"], ("enable",), {}, True),
        (["controller", "ppc"], ("controller ppc",), {}, True),
    ]
    yield d, steps
    d.stop()


def _settle():
    # Each command's effect (bumpless starts, blends) settles before the next, in both runs.
    time.sleep(0.15)


def test_every_command_kind_answers_as_from_ehs_ctl(session):
    d, steps = session
    ours = []
    with Axis(config=d.config, wait_s=20) as ax:
        ax.wait_state("enabled", 10)
        for _, args, kw, _ in steps:
            ours.append(ax.command(args[0] if args else None, *args[1:], **kw))
            _settle()
        ax.wait_state("enabled", 10)
    theirs = []
    for ctl_args, *_ in steps:
        code, out, err = d.ctl(*ctl_args)
        assert out is not None, (ctl_args, code, err)
        theirs.append((code, out))
        _settle()
    for (ctl_args, _, _, applied), r, (code, out) in zip(steps, ours, theirs):
        assert r.ok == applied, (ctl_args, r)
        assert code == (0 if applied else 1), (ctl_args, code, out)
        mine = r.as_json()
        assert mine["cycle"] > 0
        assert {k: v for k, v in mine.items() if k != "cycle"} == {
            k: v for k, v in out.items() if k not in ("cycle", "status")
        }, ctl_args


def test_check_raises_on_a_refusal_naming_the_daemons_reason(session):
    d, _ = session
    with Axis(config=d.config, wait_s=20) as ax:
        with pytest.raises(CommandRejected) as e:
            ax.command("gains ppc", gains={"k1": -5}, check=True)
    assert str(e.value) == "set-gains: rejected: controller.ppc: gains.k1 must be a positive finite number, got -5"
    assert not e.value.response.ok
