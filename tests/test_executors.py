"""Executors: serial, local process pool and Dask LocalCluster give the same bits."""

import operator

import pytest

from studies.experiment import Campaign, ControllerSpec, ParameterRange
from studies.run.pipeline import execute_campaign, plan_jobs, run_chunk
from studies.run import DaskExecutor, LocalExecutor, SerialExecutor, make_executor
from studies.run.store import ResultStore, rows_equal


def _campaign():
    return Campaign(name="exec", controllers=(ControllerSpec(name="pid"), ControllerSpec(name="proposed")),
                    scenarios=("random", "low"),
                    parameters=(ParameterRange(name="C_a", low=0.6, high=1.0),
                                ParameterRange(name="m_r", low=40.0, high=60.0)),
                    draws=4, seed=9, plant={"n_modes": 2}, duration=3.0, chunk_size=2,
                    metrics=("mse", "chattering_energy", "tip_rms"))


@pytest.fixture(scope="module")
def serial_rows():
    c = _campaign()
    with SerialExecutor() as ex:
        out = dict(ex.map_unordered(run_chunk, plan_jobs(c)))
    return [r for i in sorted(out) for r in out[i]]


@pytest.fixture(scope="module")
def pool():
    # one pool for the module: spawning workers (each imports the package) costs seconds
    with LocalExecutor(2, prefetch=1) as ex:
        yield ex


@pytest.fixture(scope="module")
def dask_executor():
    pytest.importorskip("distributed")  # the "dist" extra
    ex = DaskExecutor(workers=2, processes=False)  # threads: run_chunk keeps one plant per thread
    yield ex
    ex.close()


def _square(x):
    return x * x


def _fail_on_three(x):
    if x == 3:
        raise RuntimeError("three")
    return x


def test_local_pool_gives_the_same_bits_as_serial(serial_rows, pool, tmp_path):
    c = _campaign()
    store = ResultStore(tmp_path, config=c.resolved_config(), plan=c.chunks(), name=c.name)
    summary = execute_campaign(c, store=store, executor=pool).summary
    assert summary["runs_run"] == c.n_runs and summary["failed_runs"] == 0
    assert rows_equal(store.rows(), sorted(serial_rows, key=operator.itemgetter("run")))


def test_dask_local_cluster_gives_the_same_bits_as_serial(serial_rows, dask_executor, tmp_path):
    c = _campaign()
    store = ResultStore(tmp_path, config=c.resolved_config(), plan=c.chunks(), name=c.name)
    execute_campaign(c, store=store, executor=dask_executor)
    assert rows_equal(store.rows(), sorted(serial_rows, key=operator.itemgetter("run")))


def test_dask_map_yields_every_item_once(dask_executor):
    assert sorted(dask_executor.map_unordered(_square, range(7))) == [(i, i * i) for i in range(7)]


def test_local_pool_streams_every_item_once_and_propagates_errors(pool):
    assert sorted(pool.map_unordered(_square, range(9))) == [(i, i * i) for i in range(9)]
    with pytest.raises(RuntimeError, match="three"):
        list(pool.map_unordered(_fail_on_three, range(6)))
    assert sorted(pool.map_unordered(_square, range(3))) == [(0, 0), (1, 1), (2, 4)]  # still usable


def test_make_executor_and_bad_arguments():
    assert make_executor("serial").kind == "serial"
    with pytest.raises(ValueError, match="executor = 'cluster' is not allowed"):
        make_executor("cluster")
    with pytest.raises(ValueError, match="workers = 0 is not allowed"):
        LocalExecutor(0)
    with pytest.raises(ValueError, match="prefetch = 0 is not allowed"):
        LocalExecutor(1, prefetch=0)


def _joins(address: str, security=None) -> bool:
    """Whether a Dask client with ``security`` gets a working connection to ``address``."""
    from distributed import Client

    try:
        with Client(address, security=security, timeout=3) as c:
            return c.submit(abs, -3).result(timeout=5) == 3  # a builtin: importable by any worker
    except Exception:  # noqa: BLE001 - any refusal (handshake, closed comm, timeout) is "cannot connect"
        return False


def _bare_tls_answer(address: str) -> bytes | None:
    """What a TLS client without a certificate (not checking the server's) is sent; None if cut off."""
    import socket
    import ssl

    host, port = address.removeprefix("tls://").rsplit(":", 1)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname, ctx.verify_mode = False, ssl.CERT_NONE
    try:
        with socket.create_connection((host, int(port)), timeout=3) as raw, \
                ctx.wrap_socket(raw, server_hostname=host) as tls:
            tls.sendall(b"\0" * 8)
            return tls.recv(1024) or None  # TLS 1.3: the refusal of the missing certificate comes here
    except (ssl.SSLError, OSError):
        return None


def test_a_second_client_without_the_credentials_cannot_connect(dask_executor):
    """The LocalCluster (scheduler and every worker) speaks only TLS and demands its own certificate:
    another local user who finds the port gets nothing, with plain TCP, a certificate of their
    own, or no certificate; the cluster's own credentials do get in (the test can fail)."""
    from distributed import Security

    info = dask_executor.client.scheduler_info()
    addresses = [dask_executor.client.scheduler.address, *info["workers"]]
    assert len(addresses) == 3 and all(a.startswith("tls://127.0.0.1:") for a in addresses)
    scheduler = addresses[0]
    assert _joins(scheduler, dask_executor.security)  # holders of the credentials join
    assert not _joins(scheduler.replace("tls://", "tcp://"))
    assert not _joins(scheduler, Security.temporary())  # a throwaway CA of the attacker's own
    for address in addresses:
        assert _bare_tls_answer(address) is None
