"""The launcher's --secure: a router on the endpoint, every process its client with its own credentials,
and each process's own parser reading those flags back."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from common.access import CredentialSet, Identity, write_credentials
from common.bus import BusConfig, Shutdown
from common.errors import ConfigError
from services import supervisor
from services.estimator import node as estimator
from services.launch import cli as launch
from services.sim import server as sim_server
from services.vision import node as vision

ENDPOINT = "tcp/127.0.0.1:1"
PARSERS = {
    "sim": sim_server.build_parser,
    "estimator": estimator.build_parser,
    "vision": vision.build_parser,
    "supervisor": supervisor.build_parser,
}
IDENTITY = {
    "sim": Identity.SIM,
    "estimator": Identity.ESTIMATOR,
    "vision": Identity.VISION,
    "supervisor": Identity.SUPERVISOR,
}


def launcher_for(credentials: CredentialSet | None, *flags: str) -> launch.Launcher:
    args = launch.build_parser().parse_args(list(flags))
    args.sim_cpu = None
    with Shutdown(signals=()) as shutdown:
        console = launch.Console(io.StringIO())
        return launch.Launcher(args, ENDPOINT, console, shutdown, Path("r"), credentials)


def argv_of(launcher: launch.Launcher) -> dict[str, list[str]]:
    return {**launcher.background_argv(), "supervisor": launcher.supervisor_argv()}


def bus_config_of(name: str, argv: list[str]) -> BusConfig:
    """What the process itself makes of its argv (after ``python -m module``)."""
    return BusConfig.from_args(PARSERS[name]().parse_args(argv[3:]))


@pytest.fixture
def creds(tmp_path: Path) -> CredentialSet:
    return write_credentials(tmp_path / "credentials")


def test_secure_makes_every_process_a_client_of_the_router_as_its_own_identity(creds) -> None:
    launcher = launcher_for(creds, "--secure", "--fast")
    router = launcher.router_argv()

    assert router is not None and router[3] == "run"
    assert router[router.index("--listen") + 1] == ENDPOINT
    assert router[router.index("--users") + 1] == str(creds.users_file)
    for name, argv in argv_of(launcher).items():
        config = bus_config_of(name, argv)
        assert config.mode == "client", name
        assert config.connect == (ENDPOINT,) and config.listen == (), name
        assert config.credentials is not None and config.credentials.user == IDENTITY[name], name
        assert str(creds.file(IDENTITY[name])) in argv, name
    own = launcher.bus_config()
    assert own.mode == "client" and own.credentials is not None and own.credentials.user == Identity.VIEW


def test_without_secure_the_sim_listens_and_the_others_connect_as_peers_without_credentials() -> None:
    launcher = launcher_for(None, "--fast")

    assert launcher.router_argv() is None
    for name, argv in argv_of(launcher).items():
        config = bus_config_of(name, argv)
        assert config.mode == "peer" and config.credentials is None, name
        if name == "sim":
            assert config.listen == (ENDPOINT,) and config.connect == ()
        else:
            assert config.connect == (ENDPOINT,)
    assert launcher.bus_config() == BusConfig(connect=(ENDPOINT,))


def test_a_client_given_an_explicit_listen_endpoint_is_refused() -> None:
    args = sim_server.build_parser().parse_args(
        ["--mode", "client", "--connect", ENDPOINT, "--listen", "tcp/127.0.0.1:2"]
    )
    with pytest.raises(ConfigError, match="listen="):
        BusConfig.from_args(args)


def test_a_process_given_a_missing_credentials_file_is_refused_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json"
    args = estimator.build_parser().parse_args(
        ["--mode", "client", "--connect", ENDPOINT, "--credentials", str(missing)]
    )
    with pytest.raises(ConfigError, match="readable file") as info:
        BusConfig.from_args(args)
    assert str(missing) in str(info.value)
