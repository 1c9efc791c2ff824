"""The `gaze-realizer` command runs the subcommand chosen; `serve`'s options: defaults, the token
from the environment, refused values."""

from __future__ import annotations

import argparse
import socket
import sys
import types

import pytest

from server import app, cli


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    app.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_the_console_command_runs_the_chosen_subcommand_with_its_arguments(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[str] = []
    probe = types.ModuleType("probe_command")
    probe.add_arguments = lambda parser: parser.add_argument("--word")
    probe.run = lambda args: seen.append(args.word) or 3
    monkeypatch.setitem(sys.modules, "probe_command", probe)
    monkeypatch.setattr(cli, "COMMANDS", (*cli.COMMANDS, ("probe", "probe_command", "a probe")))
    assert cli.main(["probe", "--word", "hello"]) == 3
    assert seen == ["hello"]


def test_defaults_are_the_documented_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GAZE_REALIZER_TOKEN", raising=False)
    monkeypatch.delenv("GAZE_REALIZER_WATCH_TOKEN", raising=False)
    config = app.config_from_args(_args())
    assert (config.host, config.port, config.rate) == ("127.0.0.1", 8765, 60.0)
    assert config.token is None and config.origins is None and config.demo
    assert config.watch_token is None and config.auth_seconds == 5.0
    assert config.time_scale == 1.0 and config.max_characters == 1000


def test_options_reach_the_config(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GAZE_REALIZER_TOKEN", "from-env")
    config = app.config_from_args(
        _args(
            "--host",
            "0.0.0.0",
            "--rate",
            "30",
            "--origin",
            "https://a.example",
            "--origin",
            "https://b.example",
            "--no-demo",
            "--max-controllers",
            "3",
            "--max-bml-bytes",
            "1000",
            "--max-unread-frames",
            "3",
        )
    )
    assert config.token == "from-env"
    assert config.origins == ["https://a.example", "https://b.example"]
    assert (config.host, config.rate, config.demo) == ("0.0.0.0", 30.0, False)
    assert (config.max_controllers, config.max_bml_bytes) == (3, 1000)
    assert config.max_unread_frames == 3
    server = app.RealizerServer(config)
    assert server.world.max_controllers == 3 and server.world.rate == 30.0
    assert server.world.scene() == {"characters": [], "pawns": []}


def test_the_watch_token_comes_from_the_environment_too(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GAZE_REALIZER_TOKEN", "control")
    monkeypatch.setenv("GAZE_REALIZER_WATCH_TOKEN", "watch")
    config = app.config_from_args(_args("--auth-seconds", "2.5"))
    assert (config.token, config.watch_token, config.auth_seconds) == ("control", "watch", 2.5)


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--watch-token", "w"], "a watch token needs a control token (--token) as well"),
        (["--token", "t", "--watch-token", "t"], "the watch token must differ from the control"),
    ],
)
def test_a_watch_token_without_a_distinct_control_token_is_refused(
    argv: list[str],
    expected: str,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("GAZE_REALIZER_TOKEN", raising=False)
    monkeypatch.delenv("GAZE_REALIZER_WATCH_TOKEN", raising=False)
    assert app.run(_args(*argv, "--no-demo")) == 2
    assert expected in caplog.text


def test_an_empty_token_means_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GAZE_REALIZER_TOKEN", "")
    assert app.config_from_args(_args()).token is None


@pytest.mark.parametrize("flag", ["--rate", "--time-scale", "--stuck-seconds", "--auth-seconds"])
def test_non_positive_rates_are_refused(flag: str, caplog: pytest.LogCaptureFixture) -> None:
    assert app.run(_args(flag, "0")) == 2
    assert f"{flag} must be a positive number" in caplog.text


@pytest.mark.parametrize(
    ("flag", "value", "expected"),
    [
        ("--port", "70000", "--port must be an integer in 0..65535, got 70000"),
        ("--max-characters", "0", "--max-characters must be an integer in 1..65535 ("),
        ("--max-characters", "70000", "(binary frames number characters in 16 bits), got 70000"),
        ("--max-controllers", "0", "--max-controllers must be an integer in 1..2147483647, got 0"),
        ("--max-clients", "0", "--max-clients must be an integer in 1..2147483647, got 0"),
        ("--max-message-bytes", "0", "--max-message-bytes must be an integer in 1..4611"),
        ("--max-bml-bytes", "-5", "--max-bml-bytes must be an integer in 1..4611"),
    ],
)
def test_limits_out_of_range_are_refused_before_serving(
    flag: str, value: str, expected: str, caplog: pytest.LogCaptureFixture
) -> None:
    # Before: a traceback (0 characters, port 70000) or a server that could serve nobody.
    assert app.run(_args(flag, value, "--no-demo")) == 2
    assert expected in caplog.text


def test_a_port_in_use_is_a_clear_failure(caplog: pytest.LogCaptureFixture) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert app.run(_args("--port", str(port), "--no-demo")) == 1
    assert f"cannot serve on 127.0.0.1:{port}" in caplog.text
