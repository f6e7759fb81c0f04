"""``crane docs``: build the documentation site, warnings treated as errors."""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["add_commands", "build_docs", "packaged_docs_source", "DOCS_DIR", "PROFILES", "WARNINGS_FILE"]

#: The Sphinx source folder of a checkout (``docs/`` beside the packages).
DOCS_DIR = Path(__file__).resolve().parents[2] / "docs"
#: Results profiles: ``fast`` (CI, seconds of simulation) and ``full`` (a release).
PROFILES = ("fast", "full")
#: File in the output folder that receives Sphinx's warnings and errors (empty: a clean build).
WARNINGS_FILE = "sphinx-warnings.txt"


def build_docs(*, profile: str = "fast", out=None, config=None, source=None, builder: str = "html",
               quiet: bool = True) -> int:
    """Build the site with Sphinx, warnings as errors; return Sphinx's exit status.

    The results pages are generated during the build by running the profile's study files
    (``docs/study_<profile>.toml`` and its uncertainty campaign).

    Parameters
    ----------
    profile : {"fast", "full"}
        Which profile's study files to run.
    out : str or Path, optional
        Output folder (default ``docs/_build/<builder>``).
    config : str or Path, optional
        A study file (:func:`studies.experiment.studyfile.load_study`) replacing the profile's
        comparison study (default ``docs/study_<profile>.toml``).
    source : str or Path, optional
        Sphinx source folder (default :data:`DOCS_DIR`).
    builder : str
        Sphinx builder name.
    quiet : bool
        Print only warnings and errors.

    Returns
    -------
    int
        0 on success; non-zero if Sphinx reported an error or a warning (all of them are in
        ``out / WARNINGS_FILE``).

    Raises
    ------
    ValueError
        For an unknown profile, a missing source folder or configuration file, or a computed
        page that failed (one line: the page and the cause).
    """
    if profile not in PROFILES:
        raise ValueError(f"profile = {profile!r} is not allowed: must be one of {PROFILES}")
    source = Path(source) if source is not None else DOCS_DIR
    if not (source / "conf.py").is_file():
        raise ValueError(f"no Sphinx site at {source} (conf.py missing): `crane docs` builds the docs/ "
                         "folder of a source checkout or the sources an installed wheel ships")
    out = Path(out) if out is not None else source / "_build" / builder
    out.mkdir(parents=True, exist_ok=True)
    # -E: a fresh environment every time, so warnings of unchanged pages are reported again;
    # -w: every warning and error also goes to <out>/sphinx-warnings.txt
    args = ["-W", "--keep-going", "-E", "-b", builder, "-D", f"crane_docs_profile={profile}",
            "-w", str(out / WARNINGS_FILE)]
    if config is not None:
        config = Path(config).resolve()
        if not config.is_file():
            raise ValueError(f"study file {config} does not exist")
        args += ["-D", f"crane_docs_config={config}"]
    if quiet:
        args.append("-q")
    from sphinx.cmd.build import build_main
    from sphinx.errors import ExtensionError

    # the computed pages first, outside Sphinx: a failure is one line naming the page, and
    # Sphinx then only renders (the extension skips its own generation)
    sys.path.insert(0, str(source / "_ext"))
    try:
        import crane_docs
    finally:
        sys.path.pop(0)
    try:
        crane_docs.generate(source, profile, config)
    except ExtensionError as exc:  # one line: the page and the cause
        message = str(exc).removeprefix("crane docs: ")
        (out / WARNINGS_FILE).write_text(message + "\n")
        raise ValueError(message) from None
    return build_main(args + ["-D", "crane_docs_generated=1", str(source), str(out)])


def packaged_docs_source(work: Path) -> Path:
    """A writable copy of the docs sources a wheel ships (``studies/_shipped/docs``) in ``work``.

    Sphinx and the results pages write into the source folder (``_generated/``, ``api/``), which an
    installed package must not receive, so the sources are copied to ``work/docs`` (refreshed on
    every build; ``_generated/`` stays, so a rebuild resumes its campaign), with the shipped
    ``examples/`` beside them (the full profile's study files are ``../examples/...``).

    Raises
    ------
    ValueError
        The installed package ships no docs sources.
    """
    import shutil

    from .common import packaged_root

    packaged = packaged_root()
    if not (packaged / "docs" / "conf.py").is_file():
        raise ValueError("no docs sources here: crane docs builds the docs/ folder of a source checkout "
                         "or of an installed wheel, and this installation has neither")
    for folder in ("docs", "examples"):
        if (packaged / folder).is_dir():  # copyfile: the copies are the user's, not read-only like the package
            shutil.copytree(packaged / folder, work / folder, dirs_exist_ok=True, copy_function=shutil.copyfile)
    return work / "docs"


def _cmd_docs(args) -> int:
    from ..experiment.settings import default_output
    from .common import check_output_dir, require_extra

    # the [docs] extra, checked before the study runs
    for module in ("sphinx", "myst_parser", "numpydoc", "sphinx-mathjax-offline"):
        require_extra(module, "docs", "crane docs")
    if args.out is not None:
        check_output_dir(args.out)
    if args.config is not None and not Path(args.config).is_file():
        print(f"crane docs: error: --config {args.config} is not a file", file=sys.stderr)
        return 2
    source, out = DOCS_DIR, Path(args.out) if args.out else DOCS_DIR / "_build" / "html"
    if not (DOCS_DIR / "conf.py").is_file():  # installed from a wheel: no checkout beside the packages
        work = default_output("docs")
        try:
            source = packaged_docs_source(work / "source")
        except (ValueError, OSError) as exc:
            print(f"crane docs: error: {exc}", file=sys.stderr)
            return 2
        out = Path(args.out) if args.out else work / "html"
        print(f"crane docs: no checkout here; building the installed package's docs sources, copied into "
              f"{source}", file=sys.stderr, flush=True)
    print(f"crane docs: building the site ({args.profile} profile: the results pages run their study "
          "first) ...", file=sys.stderr, flush=True)
    try:
        status = build_docs(profile=args.profile, out=out, config=args.config, source=source,
                            quiet=not args.verbose)
    except ValueError as exc:
        print(f"crane docs: error: {exc}", file=sys.stderr)
        return 2
    if status == 0:
        print(f"crane docs: built {out / 'index.html'} ({args.profile} profile)")
    else:
        print(f"crane docs: the build reported warnings or errors (warnings are errors): see "
              f"{out / WARNINGS_FILE}", file=sys.stderr)
    return status


def add_commands(subparsers) -> None:
    """Add ``crane docs`` to the ``crane`` command line.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``crane`` parser's subcommands.
    """
    p = subparsers.add_parser(
        "docs", help="build the documentation site (warnings are errors)",
        description="Build the documentation site with Sphinx, warnings treated as errors. The results "
                    "pages are generated during the build by running the chosen profile's study files "
                    "(docs/study_<profile>.toml and its uncertainty campaign).")
    p.add_argument("--profile", choices=PROFILES, default="fast",
                   help="fast: a few seconds of simulation (CI); full: the release study (default fast)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default docs/_build/html in a checkout; installed from a wheel, "
                        "results/docs/html, built from a copy of the shipped sources in results/docs/source)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="study file replacing the comparison study (default docs/study_<profile>.toml)")
    p.add_argument("--verbose", action="store_true", help="show Sphinx's progress output")
    p.set_defaults(func=_cmd_docs)
