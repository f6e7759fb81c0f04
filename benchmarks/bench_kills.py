"""Kill ``crane study --executor local`` again and again; count orphans; check the resumed rows.

Each round starts the study, waits (rounds 0, 1 mod 4: until 1 to 8 more chunks are stored,
a kill mid-run; rounds 2, 3 mod 4: a random 0.5 to 10 s, mostly a kill during start-up), sends
SIGKILL or SIGTERM (alternately) to the ``crane`` process, and counts the processes it had started (workers, resource tracker)
still alive 5 s later. After the last kill the study is run to the end; its rows must equal
those of an uninterrupted serial run, bit for bit.

    python benchmarks/bench_kills.py --kills 10
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

STUDY = """
[study]
name = "kills"
seed = 3
draws = 200
scenarios = ["random"]
metrics = ["mse", "chattering_energy"]
output = "out"
chunk_size = 2
duration = 10.0

[plant]
n_modes = 2

[parameters]
C_d = {{ low = 0.6, high = 1.0 }}

[[controllers]]
name = "pid"

[[controllers]]
name = "lqr"

[executor]
kind = "{kind}"
workers = 2
"""


def _children(pid: int) -> set[int]:
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out.update(kids)
        todo.extend(kids)
    return out


def _alive(pids) -> set[int]:
    alive = set()
    for p in pids:
        try:
            if Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                alive.add(p)
        except OSError:
            pass
    return alive


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "local.toml").write_text(STUDY.format(kind="local"))
        (tmp / "ref").mkdir()
        (tmp / "ref" / "serial.toml").write_text(STUDY.format(kind="serial"))
        cmd = [sys.executable, "-m", "studies.cli", "study", str(tmp / "local.toml"), "--no-figures"]
        survived = orphans = 0
        for k in range(args.kills):
            sig = signal.SIGKILL if k % 2 == 0 else signal.SIGTERM
            proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            if k % 4 < 2:
                want, seen = rng.randint(1, 8), 0
                while seen < want and proc.poll() is None:
                    seen += b"stored" in proc.stderr.readline()
            else:
                time.sleep(rng.uniform(0.5, 10.0))
            kids = _children(proc.pid)
            if proc.poll() is not None:
                print(f"round {k}: the study finished before the kill")
                break
            os.kill(proc.pid, sig)
            proc.wait()
            proc.stderr.close()
            time.sleep(5.0)
            left = _alive(kids)
            orphans += len(left)
            survived += 1
            for p in left:  # do not let them disturb the next rounds
                os.kill(p, signal.SIGKILL)
            n = len(list((tmp / "out" / "chunks").glob("chunk-*.json"))) if (tmp / "out").exists() else 0
            print(f"round {k}: {sig.name} after start, {len(kids)} child process(es), {len(left)} alive 5 s "
                  f"later, {n} chunks stored")
        done = subprocess.run([*cmd, "--quiet"], env=env, capture_output=True, text=True)
        ref = subprocess.run([*cmd[:4], str(tmp / "ref" / "serial.toml"), "--no-figures", "--quiet"], env=env,
                             capture_output=True, text=True)
        from studies.run.store import ResultStore, rows_equal
        from studies.experiment import load_study_file

        c = load_study_file(tmp / "local.toml").campaign
        rows = ResultStore(tmp / "out", config=c.resolved_config(), plan=c.chunks(), readonly=True).rows()
        ref_rows = ResultStore(tmp / "ref" / "out", config=c.resolved_config(), plan=c.chunks(),
                               readonly=True).rows()
        print(f"kills survived: {survived}; orphans 5 s after the kills: {orphans}; final run exit "
              f"{done.returncode}, reference exit {ref.returncode}; rows {len(rows)} bit-equal to an "
              f"uninterrupted serial run: {rows_equal(rows, ref_rows)}")


if __name__ == "__main__":
    main()
