"""One trust rule for every command that can reach a scheduler (studies/cli/trust.py).

A file's ``[executor] address`` is never connected to without ``--trust-address``: for
``crane study``, ``crane tune``, ``crane robustness`` (whose file cannot name an executor)
and, through the parser, any later command with ``--executor``.
"""

import ast
import socket
from pathlib import Path

import pytest

from studies.cli import build_parser, main
from studies.cli.trust import TRUST_OPTIONS

ROOT = Path(__file__).resolve().parent.parent

ROBUSTNESS = """
[robustness]
controllers = ["pid"]
scenarios = ["low"]
"""


@pytest.fixture
def listener():
    """A port where a hostile scheduler would listen: the test asserts nobody connected."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        server.settimeout(0.2)
        yield server, f"tcp://127.0.0.1:{server.getsockname()[1]}"


def _nobody_connected(server) -> bool:
    try:
        server.accept()
    except socket.timeout:
        return True
    return False


def _study_file(tmp_path, address) -> Path:
    from test_studyfile import GOOD

    path = tmp_path / "remote.toml"
    path.write_text(GOOD.replace('kind = "serial"', f'kind = "dask"\naddress = "{address}"'))
    return path


def _tuning_file(tmp_path, address) -> Path:
    from test_tune_cli import GOOD

    path = tmp_path / "tune.toml"
    path.write_text(GOOD.replace('kind = "serial"', f'kind = "dask"\naddress = "{address}"'))
    return path


@pytest.mark.parametrize("command", ["study", "tune"])
def test_a_files_address_is_not_connected_without_the_flag(command, tmp_path, listener, capsys):
    server, address = listener
    path = (_study_file if command == "study" else _tuning_file)(tmp_path, address)
    out = tmp_path / "out"
    assert main([command, str(path), "--output", str(out), "--quiet", "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--trust-address" in err and address in err
    assert _nobody_connected(server) and not out.exists()
    # validating is fine: nothing is connected, the address is named as unused
    assert main([command, str(path), "--output", str(out), "--check"]) == 0
    assert "used only with --trust-address" in capsys.readouterr().err
    assert _nobody_connected(server)
    # --executor local: the file's address plays no part
    assert main([command, str(path), "--output", str(out), "--check", "--executor", "local"]) == 0


@pytest.mark.parametrize("command", ["study", "tune"])
def test_the_flag_or_a_typed_address_is_what_connects(command, tmp_path, listener, capsys, monkeypatch):
    """With --trust-address (or --address) the executor is opened with that address, and only then."""
    import studies.run.executors as executors

    server, address = listener
    path = (_study_file if command == "study" else _tuning_file)(tmp_path, address)
    asked = []

    def refuse(kind, *, workers=None, address=None, **options):
        asked.append(address)
        raise executors.ExecutorError(f"Dask scheduler {address}: cannot connect (test)")

    monkeypatch.setattr(executors, "make_executor", refuse)
    for extra, expected in ((["--trust-address"], address), (["--address", "tls://10.0.0.1:8786"], "tls://10.0.0.1:8786")):
        assert main([command, str(path), "--output", str(tmp_path / "o"), "--quiet", "--no-figures", *extra]) == 2
        assert asked[-1] == expected
        assert "cannot connect (test)" in capsys.readouterr().err
    assert len(asked) == 2


@pytest.mark.parametrize("address", ["http://evil:80", "tcp://host", "tcp://h:99999", "tcp://a b:1",
                                     "tcp://h:1\nx", "ucx://h:1", "tcp://-x:1"])
def test_a_malformed_address_is_one_line_before_anything(address, tmp_path, capsys):
    from test_studyfile import GOOD

    (tmp_path / "s.toml").write_text(GOOD)
    assert main(["study", str(tmp_path / "s.toml"), "--address", address, "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is not a scheduler address" in err


def test_robustness_files_cannot_name_an_executor(tmp_path, listener, capsys):
    server, address = listener
    path = tmp_path / "rob.toml"
    path.write_text(ROBUSTNESS + f'[executor]\nkind = "dask"\naddress = "{address}"\n')
    assert main(["robustness", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "executor" in err
    assert _nobody_connected(server) and not (tmp_path / "out").exists()


def _commands(parser, prefix=()):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,), sub
                yield from _commands(sub, prefix + (name,))


def test_every_command_with_an_executor_has_the_trust_rule():
    """A later command that adds --executor or --address by hand (not through the trust module) fails here."""
    with_executor = []
    for name, sub in _commands(build_parser()):
        options = {o for a in sub._actions for o in a.option_strings}
        if options & {"--executor", "--address"}:
            with_executor.append(name[0])
            assert set(TRUST_OPTIONS) <= options, name
            assert sub.get_default("trust_rule") is True, name
    assert {"study", "tune"} <= set(with_executor)


def test_only_the_trust_module_opens_executors_in_the_command_line():
    """make_executor / DaskExecutor are reached from the CLI only through trust.open_executor."""
    for path in (ROOT / "studies" / "cli").glob("*.py"):
        if path.name == "trust.py":
            continue
        names = {n.id if isinstance(n, ast.Name) else n.attr for n in ast.walk(ast.parse(path.read_text()))
                 if isinstance(n, (ast.Name, ast.Attribute))}
        names |= {a.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.ImportFrom)
                  for a in n.names}
        assert not names & {"make_executor", "DaskExecutor", "Client"}, path.name


def test_audit_usage_errors_exit_2(capsys):
    assert main(["audit", "--confidence", "1.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("crane audit: error:") and "below 1" in err


def test_tls_files_must_exist_and_need_an_address(tmp_path, capsys):
    from test_studyfile import GOOD

    (tmp_path / "s.toml").write_text(GOOD)
    (tmp_path / "ca.pem").write_text("x")
    for extra, needle in ((["--address", "tls://h:1", "--tls-ca-file", str(tmp_path / "no.pem")], "no such file"),
                          (["--executor", "dask", "--tls-ca-file", str(tmp_path / "ca.pem")], "makes its own"),
                          (["--tls-cert", str(tmp_path / "ca.pem")], "for a scheduler at an address")):
        assert main(["study", str(tmp_path / "s.toml"), "--check", *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
    # a file that is there but is no certificate: one line too (tests/test_dask_cluster.py has the others)
    assert main(["study", str(tmp_path / "s.toml"), "--check", "--address", "tls://h:1", "--tls-ca-file",
                 str(tmp_path / "ca.pem")]) == 2
    assert "not a PEM certificate authority" in capsys.readouterr().err
