"""The cost of the hardened compile cache: CPU of a plant build, this code against an older commit.

Both versions of ``ocp_crane.codegen`` (and its ``_cache``) are loaded in this process (the
old one from ``git show REF:...``) and a :class:`ocp_crane.Plant` is built with each in turn,
alternated:

- *cold*: an empty cache folder (the build compiles the plant's C code with gcc: the CPU of
  the compiler is counted, ``RUSAGE_CHILDREN``);
- *warm*: the artefact is in the cache; the new code's per-process state (private folder and
  copies) is dropped before every build, so each build checks the folders, verifies,
  writes a private copy and loads it, as a fresh worker process does, while the old code
  reloads the same path (the loader reuses it: its cheapest case).

    python benchmarks/bench_cache.py [--ref main] [--cold 2] [--warm 10]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT)]


def _cpu() -> float:
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def _old_codegen(ref: str, folder: Path):
    """``ocp_crane.codegen`` of commit ``ref`` as a module of its own (``old_ocp_codegen``)."""
    pkg = folder / "old_ocp_codegen"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in ("codegen.py", "_cache.py"):
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:ocp_crane/{name}"], check=True,
                              capture_output=True, text=True).stdout
        (pkg / name).write_text(text)
    spec = importlib.util.spec_from_file_location("old_ocp_codegen", pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["old_ocp_codegen"] = module
    spec.loader.exec_module(module)
    import old_ocp_codegen.codegen as old  # noqa: E402

    return old


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default="main", help="the commit to compare with (default main)")
    ap.add_argument("--cold", type=int, default=2, help="cold builds per version")
    ap.add_argument("--warm", type=int, default=10, help="warm builds per version")
    args = ap.parse_args()

    import ocp_crane.plant as plant_module
    from ocp_crane import CraneModel, CraneParams, Plant, _cache, codegen

    work = Path(tempfile.mkdtemp(prefix="bench-cache-"))
    os.environ[_cache.KEY_DIR_ENV] = str(work / "key")
    old = _old_codegen(args.ref, work)
    model = CraneModel(CraneParams())
    versions = {"old": old.compile_function, "new": codegen.compile_function}

    def build(version: str, cache: Path) -> float:
        os.environ["OCP_CRANE_CACHE"] = str(cache)
        if version == "new":  # a fresh process's state: folder walk, verify, private copy, load
            _cache._PRIVATE.clear()
            _cache._COPIES.clear()
        plant_module.compile_function = versions[version]
        start = _cpu()
        Plant(model, dt=0.1)
        return _cpu() - start

    load = os.getloadavg()
    times = {(v, kind): [] for v in versions for kind in ("cold", "warm")}
    for i in range(args.cold):
        for v in (("old", "new") if i % 2 == 0 else ("new", "old")):
            times[v, "cold"].append(build(v, work / f"cold-{v}-{i}"))
    for v in versions:
        build(v, work / f"warm-{v}")  # fill
    for i in range(args.warm):
        for v in (("old", "new") if i % 2 == 0 else ("new", "old")):
            times[v, "warm"].append(build(v, work / f"warm-{v}"))
    plant_module.compile_function = codegen.compile_function
    print(f"load average at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, at end "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {os.cpu_count()} CPUs")
    for kind in ("cold", "warm"):
        o, n = times["old", kind], times["new", kind]
        mo, mn = sorted(o)[len(o) // 2], sorted(n)[len(n) // 2]
        print(f"{kind}: plant build CPU, median of {len(o)}: {args.ref} {mo * 1e3:.1f} ms, this tree "
              f"{mn * 1e3:.1f} ms; ratio new/old {mn / mo:.3f} (sum {sum(n) / sum(o):.3f})")


if __name__ == "__main__":
    main()
