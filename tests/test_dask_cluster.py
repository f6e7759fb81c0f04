"""Running on a Dask cluster: workers with other code refused, a study whose workers all die
ends with a one-line timeout (its chunks kept for resume), chunks submitted in bounded batches,
TLS mistakes as one line (docs/cluster.md)."""

import datetime
import ipaddress
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")  # the "dist" extra

from studies.cli import main  # noqa: E402
from studies.run.executors import DaskExecutor, ExecutorError  # noqa: E402
from studies.run.versions import code_versions, version_differences  # noqa: E402

from test_studyfile import GOOD  # noqa: E402

#: A source digest no checkout has (16 hex digits, like studies.run.versions.DIGEST_CHARS).
OTHER_DIGEST = "0123456789abcdef"
#: The test clusters' dashboard is off and their scheduler binds no fixed port: without a
#: dashboard it still serves its HTTP routes (health, metrics) on 8787 by default, and warns
#: "Port 8787 is already in use" whenever another cluster holds it; port 0 takes a free one.
NO_DASHBOARD = {"dashboard_address": None, "scheduler_kwargs": {"dashboard": False, "dashboard_address": "127.0.0.1:0"}}


# -- certificates: two certificate authorities, each with one certificate for 127.0.0.1 ---------------------
def _make_tls(folder: Path, name: str) -> dict:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    def build(subject, issuer, public, signer, ca):
        now = datetime.datetime.now(datetime.timezone.utc)
        b = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
             .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)])).public_key(public)
             .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(hours=1))
             .not_valid_after(now + datetime.timedelta(days=1))
             .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if not ca:
            b = b.add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                             x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                                critical=False)
        return b.sign(signer, hashes.SHA256()).public_bytes(serialization.Encoding.PEM)

    folder.mkdir(parents=True)
    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    (folder / "ca.pem").write_bytes(build(f"{name} CA", f"{name} CA", ca_key.public_key(), ca_key, True))
    pem_key = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    (folder / "node.pem").write_bytes(build(name, f"{name} CA", key.public_key(), ca_key, False) + pem_key)
    return {"ca": str(folder / "ca.pem"), "cert": str(folder / "node.pem")}


@pytest.fixture(scope="module")
def tls(tmp_path_factory):
    """A TLS scheduler (no worker: these tests never get past the handshake) and two CAs' files."""
    pytest.importorskip("cryptography")
    from distributed import LocalCluster, Security

    root = tmp_path_factory.mktemp("tls")
    ours, theirs = _make_tls(root / "ours", "ours"), _make_tls(root / "theirs", "theirs")
    security = Security(tls_ca_file=ours["ca"], tls_scheduler_cert=ours["cert"], tls_worker_cert=ours["cert"],
                        tls_client_cert=ours["cert"], require_encryption=True)
    with LocalCluster(n_workers=0, processes=False, protocol="tls://", host="127.0.0.1", security=security,
                      **NO_DASHBOARD) as cluster:
        garbage = root / "garbage.pem"
        garbage.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n")
        yield {"address": cluster.scheduler_address, "ours": ours, "theirs": theirs, "root": root,
               "garbage": str(garbage)}


def _one_line_error(argv, capsys, status=2) -> str:
    assert main(argv) == status
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def _study(tmp_path, text=GOOD) -> list:
    (tmp_path / "s.toml").write_text(text)
    return ["study", str(tmp_path / "s.toml"), "--output", str(tmp_path / "out"), "--quiet", "--no-figures"]


#: (case, options as a function of the fixture, words of the one line)
TLS_MISTAKES = [
    ("missing certificate", lambda t: ["--address", t["address"], "--tls-ca-file", t["ours"]["ca"], "--tls-cert",
                                       str(t["root"] / "none.pem")], ["--tls-cert", "no such file"]),
    ("certificate file not a certificate", lambda t: ["--address", t["address"], "--tls-ca-file", t["ours"]["ca"],
                                                      "--tls-cert", t["garbage"]], ["--tls-cert", "not a PEM certificate"]),
    ("CA file not a certificate", lambda t: ["--address", t["address"], "--tls-ca-file", t["garbage"],
                                             "--tls-cert", t["ours"]["cert"]],
     ["--tls-ca-file", "not a PEM certificate authority"]),
    ("tcp:// with TLS files", lambda t: ["--address", t["address"].replace("tls://", "tcp://"), "--tls-ca-file",
                                         t["ours"]["ca"], "--tls-cert", t["ours"]["cert"]], ["plain tcp://", "tls://"]),
    ("tcp:// where TLS is required", lambda t: ["--address", t["address"].replace("tls://", "tcp://")],
     ["closed the connection", "requires TLS", "tls://"]),
    ("tls:// without TLS files", lambda t: ["--address", t["address"]], ["speaks TLS", "--tls-ca-file"]),
    ("wrong CA", lambda t: ["--address", t["address"], "--tls-ca-file", t["theirs"]["ca"], "--tls-cert",
                            t["ours"]["cert"]], ["wrong CA"]),
    ("client certificate of another CA", lambda t: ["--address", t["address"], "--tls-ca-file", t["ours"]["ca"],
                                                    "--tls-cert", t["theirs"]["cert"]], ["refused our"]),
]


@pytest.mark.parametrize("case, options, words", TLS_MISTAKES, ids=[c[0] for c in TLS_MISTAKES])
def test_a_tls_mistake_is_one_line_exit_2(case, options, words, tls, tmp_path, capsys):
    err = _one_line_error(_study(tmp_path) + options(tls), capsys)
    assert err.startswith("crane study: error:") and all(w in err for w in words), err
    assert not list((tmp_path / "out" / "chunks").glob("chunk-*"))


def test_the_right_tls_files_connect(tls):
    """The same scheduler with the cluster's own files gets past the handshake (so the mistakes above can fail)."""
    with DaskExecutor(tls["address"], security={"tls_ca_file": tls["ours"]["ca"], "tls_cert": tls["ours"]["cert"]}) as ex:
        assert ex.client.scheduler_info()["address"] == tls["address"]


@pytest.fixture(scope="module")
def other_code_worker():
    """A scheduler with one worker *process* that says it runs other source (its digest replaced)."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", protocol="tcp://",
                      **NO_DASHBOARD) as cluster, Client(cluster) as client:
        # in the worker process only: what a worker started from an edited checkout would compute
        client.run(exec, f"import studies.run.versions as v; v._SOURCE_DIGEST = {OTHER_DIGEST!r}")
        yield cluster.scheduler_address, list(client.scheduler_info()["workers"])[0]


def test_a_worker_with_other_code_is_refused_with_one_line_before_any_chunk(other_code_worker, tmp_path, capsys):
    address, worker = other_code_worker
    err = _one_line_error(_study(tmp_path) + ["--address", address], capsys)
    assert f"Dask worker {worker} runs other code" in err
    assert f"source digest {OTHER_DIGEST} (client {code_versions()['source']})" in err
    assert not list((tmp_path / "out" / "chunks").glob("chunk-*"))  # nothing ran


def test_version_differences_name_each_entry():
    mine = code_versions()
    assert set(mine) == {"ocp-crane", "source", "numpy", "scipy", "casadi", "torch"}
    assert version_differences(mine, dict(mine)) == []
    assert version_differences(mine, dict(mine, scipy="1.0", source="x")) == [
        f"source digest x (client {mine['source']})", f"scipy 1.0 (client {mine['scipy']})"]
    assert version_differences(mine, {k: v for k, v in mine.items() if k != "torch"}) == [
        f"torch missing (client {mine['torch']})"]
    assert version_differences(mine, None)[0].startswith("no version answer")


def _chunk_files(folder: Path) -> list:
    return sorted((folder / "chunks").glob("chunk-*"))


@pytest.mark.slow  # flaky in a full session (an asyncio object of an earlier event loop; once a hang): -m slow
def test_a_study_whose_workers_all_die_ends_with_a_one_line_timeout_and_resumes(tmp_path, capsys):
    """The only worker removed after the first stored chunk (in-process, to keep the test cheap: the
    client sees what it sees when a worker process is SIGKILLed, a worker gone with chunks in flight,
    as benchmarks/dask_cluster.py does with real `dask worker` processes): the study stops after
    --worker-timeout with one line (chunks stored, how to resume); the stored chunks are kept and a
    rerun runs only the others."""
    from distributed import LocalCluster

    from studies.experiment.studyfile import load_study_file

    argv = _study(tmp_path, GOOD.replace("draws = 2", "draws = 6"))
    n = len(load_study_file(tmp_path / "s.toml").campaign.chunks())
    out = tmp_path / "out"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1", protocol="tcp://",
                      **NO_DASHBOARD) as cluster:
        def remove_after_first_chunk():
            deadline = time.monotonic() + 120
            while not _chunk_files(out) and time.monotonic() < deadline:
                time.sleep(0.02)
            cluster.scale(0)

        killer = threading.Thread(target=remove_after_first_chunk, daemon=True)
        killer.start()
        try:
            start = time.monotonic()
            err = _one_line_error(argv + ["--address", cluster.scheduler_address, "--worker-timeout", "2"], capsys,
                                  status=1)
            took = time.monotonic() - start
        finally:
            killer.join()
    kept = {p.name: p.read_bytes() for p in _chunk_files(out)}
    assert 1 <= len(kept) < n
    assert "no Dask worker" in err and "for 2 s" in err
    assert f"{len(kept)} of {n} chunks are stored in {out}" in err and "run the same command again to resume" in err, err
    assert took < 100
    # resume (serially: the executor is not part of a run's bits): only the missing chunks run
    assert main(argv + ["--executor", "serial"]) == 0
    assert f"resuming: {len(kept)} of {n} chunks already stored" in capsys.readouterr().out
    assert len(_chunk_files(out)) == n
    assert all((out / "chunks" / name).read_bytes() == data for name, data in kept.items())


def _slow_square(x):
    time.sleep(0.02)
    return x * x


def test_chunks_are_submitted_in_bounded_batches():
    """At most prefetch x threads chunks wait or run on the scheduler at any time (counted there), and
    the scheduler never holds more than a few finished ones besides; every item comes back once."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, host="127.0.0.1", protocol="tcp://",
                      **NO_DASHBOARD) as cluster, Client(cluster) as client:
        ex = DaskExecutor(client=client, prefetch=2)
        unfinished, held = [], []
        out = []
        for pos, value in ex.map_unordered(_slow_square, range(30)):
            states = [t.state for t in list(cluster.scheduler.tasks.values())]
            unfinished.append(sum(s in ("waiting", "queued", "processing", "no-worker") for s in states))
            held.append(len(states))
            out.append((pos, value))
        assert sorted(out) == [(i, i * i) for i in range(30)]
        assert max(unfinished) <= 2 * 2 and max(held) <= 2 * 2 * 2  # not all 30 at once
        assert max(unfinished) >= 2  # both workers fed


def test_worker_timeout_and_prefetch_are_checked():
    with pytest.raises(ValueError, match=r"worker_timeout = 0 is not allowed"):
        DaskExecutor(client=object(), worker_timeout=0)
    with pytest.raises(ValueError, match=r"prefetch = 0 is not allowed"):
        DaskExecutor(client=object(), prefetch=0)


def test_an_unreachable_scheduler_is_one_line():
    with pytest.raises(ExecutorError, match=r"^Dask scheduler tcp://127\.0\.0\.1:9: cannot connect"):
        DaskExecutor("tcp://127.0.0.1:9", connect_timeout=2)


def _where(x):
    from distributed import get_worker

    return get_worker().address


@pytest.mark.slow
def test_a_worker_with_other_code_that_joins_later_gets_no_chunk(capsys):
    """A `dask worker` process that joins after the start and runs other code (its digest replaced)
    is named in one warning line and never given a chunk; the checked worker runs them all."""
    import subprocess
    import sys

    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1", protocol="tcp://",
                      **NO_DASHBOARD) as cluster, Client(cluster) as client:
        good = list(client.scheduler_info()["workers"])[0]
        ex = DaskExecutor(client=client)
        late = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", cluster.scheduler_address,
                                 "--nthreads", "1", "--no-nanny", "--no-dashboard"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 120
            while len(client.scheduler_info()["workers"]) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            bad = next(w for w in client.scheduler_info()["workers"] if w != good)
            client.run(exec, f"import studies.run.versions as v; v._SOURCE_DIGEST = {OTHER_DIGEST!r}", workers=[bad])
            where = [address for _, address in ex.map_unordered(_where, range(12))]
        finally:
            late.kill()
            late.wait()
    assert where == [good] * 12
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "runs other code" in ln]
    assert len(lines) == 1 and bad in lines[0] and f"source digest {OTHER_DIGEST}" in lines[0]
    assert "it gets no chunk" in lines[0]
