"""``koopnav-sim``: every subcommand parses and documents its options; the relay's help needs
neither mujoco nor torch."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_client.cli import build_parser, main

REPO = Path(__file__).resolve().parents[3]
COMMANDS = ["assets", "collect", "fit", "bench-predict", "navigate", "bench-nav", "gen-scenarios",
            "demo", "track", "bench-track", "relay"]


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_the_subcommands_keep_their_names_and_every_option_says_what_it_does() -> None:
    """Every option has help; every option that takes a value and is not required shows its
    default (the formatter appends it, or the help says what happens without the option)."""
    commands = _subparsers(build_parser())
    assert list(commands) == COMMANDS
    parsers = {**commands, **{f"assets {k}": v for k, v in
                              _subparsers(commands["assets"]).items()},
               **{f"relay {k}": v for k, v in _subparsers(commands["relay"]).items()}}
    assert "relay collect" in parsers
    missing: list[str] = []
    for name, p in parsers.items():
        formatter = p._get_formatter()
        for a in p._actions:
            if not a.option_strings or a.option_strings == ["-h", "--help"]:
                continue
            assert a.help, f"{name} {a.option_strings} has no help"
            shown = formatter._get_help_string(a) or ""
            if a.nargs != 0 and not a.required and "default" not in shown:
                missing.append(f"{name} {a.option_strings[0]}")
            assert "(default: )" not in shown, f"{name} {a.option_strings[0]}: empty default"
        text = p.format_help()
        assert "issue" not in text, name
    assert not missing, f"options that do not show their default: {missing}"
    help_of = {a.dest: a.help for a in commands["navigate"]._actions}
    assert commands["navigate"].format_help().count("(default: 0.25)") == 1
    assert help_of["assets"] and "KOOPNAV_G1_ASSETS" in str(help_of["assets"])


@pytest.mark.parametrize("command", COMMANDS)
def test_help_exits_zero(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0 and f"koopnav-sim {command}" in capsys.readouterr().out


def test_relay_help_needs_neither_mujoco_nor_torch() -> None:
    code = ("import sys; sys.modules['mujoco'] = None; sys.modules['torch'] = None\n"
            "from sim_client.cli import main\n"
            "sys.exit(main(['relay', '--help']))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "--backend {unitree,homie}" in r.stdout and "(default: 0.3)" in r.stdout


def test_gen_scenarios_writes_valid_maps(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    from sim_client.nav.scenarios import load

    assert main(["gen-scenarios", "--family", "lz", "--count", "2", "--seed", "4",
                 "--out", str(tmp_path)]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [Path(x["file"]).name for x in lines] == ["lz_0004.json", "lz_0005.json"]
    assert all(0.55 <= x["min_width"] <= 0.9 for x in lines)
    assert load(lines[0]["file"]).name == "lz_0004"
    assert main(["gen-scenarios", "--family", "lz", "--count", "0", "--out", str(tmp_path)]) == 2
