"""Mutation testing by hand-written mutations: does the test suite notice a wrong number?

    python tools/mutate.py tools/mutations/report.yaml            # every mutation of the spec
    python tools/mutate.py SPEC --only escape-over-all-trials      # one of them
    python tools/mutate.py SPEC --in-place                         # mutate the working tree itself

A spec (YAML or JSON) is a list of mutations, or ``{"mutations": [...]}``; each mutation is

    name:    a short label (default: file:find)
    file:    a path relative to the repository root
    find:    text that must occur in the file exactly once (or ``count`` times)
    replace: what it becomes
    count:   how many occurrences to replace (default 1; they must all be there)
    tests:   a pytest selection (a string or a list: files, ``file::test`` ids, ``-k`` expressions
             as separate items) run with ``-x -q``

For each mutation the tool applies it, runs its tests, and restores the file. A mutation is
*killed* when the tests fail (pytest exit 1), *survived* when they pass (exit 0), and an *error*
otherwise (the tests did not run: a collection error, no test selected, a timeout), reported
apart and not counted as killed. Before the mutations, every distinct selection is run once on the
unmutated code (the baseline): a selection that fails there makes its mutations meaningless, and
the tool stops. The table at the end gives each result and the kill rate (killed / (killed +
survived)).

Where it runs: by default on a copy of the repository in a temporary folder (``.git``, ``.venv``,
caches and run folders left out), imported through ``PYTHONPATH`` ahead of the editable install,
with ``surfvar/importers``, ``surfvar/plugins`` and ``surfvar/sample_systems`` linked inside the
copied package as the editable install maps them, and ``../shared`` beside the copy linked to the
real one (the tests read real files from there). The working tree is never touched, so the tool
can run while you work. The baseline checks that the copy is the code imported. ``--in-place``
mutates the working tree instead (each file is backed up beside itself as ``FILE.mutate-backup``
and restored after each run, on Ctrl-C and at exit; a backup left by a crash is restored at the
next start) — for a checkout without the editable layout; nothing else may use the tree meanwhile.

Only the named tests run, so a spec's selections should be the tests that claim to pin the
mutated behaviour (fast ones); the exit status is 0 when every mutation was killed, 1 when some
survived, 2 for errors (a bad spec, a failing baseline, a mutation that could not run).
"""
from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns(".git", ".venv", "venv", "__pycache__", "*.pyc", ".pytest_cache", "*.egg-info",
                                "runs", "build", "dist", "*.mutate-backup")
#: folders the editable install maps into the surfvar package (pyproject's package-dir)
PACKAGE_LINKS = {"importers": "importers", "plugins": "plugins", "sample_systems": "sample_systems"}
BACKUP = ".mutate-backup"


class SpecError(Exception):
    pass


@dataclass
class Mutation:
    name: str
    file: str
    find: str
    replace: str
    tests: list
    count: int = 1
    result: str = ""
    seconds: float = 0.0
    detail: str = ""
    extra: dict = field(default_factory=dict)


def load_spec(path: Path) -> list[Mutation]:
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        data = json.loads(text)
    else:
        import yaml

        data = yaml.safe_load(text)
    if isinstance(data, dict):
        data = data.get("mutations")
    if not isinstance(data, list) or not data:
        raise SpecError(f"{path}: expected a list of mutations (or a mapping with 'mutations')")
    out = []
    for i, m in enumerate(data, 1):
        if not isinstance(m, dict):
            raise SpecError(f"{path}: mutation {i} is not a mapping")
        missing = [k for k in ("file", "find", "replace", "tests") if k not in m]
        if missing:
            raise SpecError(f"{path}: mutation {i} lacks {', '.join(missing)}")
        tests = m["tests"]
        tests = [tests] if isinstance(tests, str) else [str(t) for t in tests]
        if not tests:
            raise SpecError(f"{path}: mutation {i} names no tests")
        count = int(m.get("count", 1))
        if count < 1:
            raise SpecError(f"{path}: mutation {i}: count must be >= 1")
        if str(m["find"]) == str(m["replace"]):
            raise SpecError(f"{path}: mutation {i}: find and replace are the same text")
        out.append(Mutation(str(m.get("name") or f"{m['file']}:{str(m['find'])[:30]}"), str(m["file"]),
                            str(m["find"]), str(m["replace"]), tests, count))
    names = [m.name for m in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpecError(f"{path}: mutation names used twice: {', '.join(dup)}")
    return out


def mutated(text: str, m: Mutation) -> str:
    n = text.count(m.find)
    if n != m.count:
        raise SpecError(f"{m.name}: {m.file} holds the text to find {n} time(s), the spec expects {m.count}: "
                        f"{m.find[:60]!r}")
    return text.replace(m.find, m.replace)


class Workspace:
    """Where the mutations are applied and the tests run: a copy (default) or the tree itself."""

    def __init__(self, root: Path, in_place: bool):
        self.source = root
        self.in_place = in_place
        self.tmp = None
        self.backups: dict[Path, Path] = {}
        if in_place:
            self.root = root
            self._restore_leftovers()
        else:
            self.tmp = Path(tempfile.mkdtemp(prefix="surfvar-mutate-"))
            self.root = self.tmp / "repo"
            shutil.copytree(root, self.root, ignore=IGNORE, symlinks=True)
            pkg = self.root / "surfvar"
            for name, target in PACKAGE_LINKS.items():
                if (self.root / target).is_dir() and not (pkg / name).exists():
                    (pkg / name).symlink_to(Path("..") / target, target_is_directory=True)
            shared = root.parent / "shared"
            if shared.exists():
                (self.tmp / "shared").symlink_to(shared.resolve(), target_is_directory=True)

    def env(self) -> dict:
        env = dict(os.environ)
        if not self.in_place:
            env["PYTHONPATH"] = str(self.root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        return env

    def _restore_leftovers(self) -> None:
        for b in self.root.rglob(f"*{BACKUP}"):
            orig = b.with_name(b.name[: -len(BACKUP)])
            shutil.copy2(b, orig)
            b.unlink()
            print(f"restored {orig.relative_to(self.root)} from a backup an interrupted run left", file=sys.stderr)

    def apply(self, m: Mutation) -> None:
        p = self.root / m.file
        if not p.is_file():
            raise SpecError(f"{m.name}: no file {m.file} in {self.source}")
        text = p.read_text(encoding="utf-8")
        new = mutated(text, m)
        if self.in_place:
            b = p.with_name(p.name + BACKUP)
            shutil.copy2(p, b)
            self.backups[p] = b
        else:
            self.backups[p] = None
            m.extra["original"] = text
        p.write_text(new, encoding="utf-8")

    def restore(self, m: Mutation) -> None:
        p = self.root / m.file
        if p not in self.backups:
            return
        b = self.backups.pop(p)
        if b is not None:
            shutil.copy2(b, p)
            b.unlink()
        else:
            p.write_text(m.extra.pop("original"), encoding="utf-8")

    def restore_all(self) -> None:
        for p, b in list(self.backups.items()):
            if b is not None and b.exists():
                shutil.copy2(b, p)
                b.unlink()
            self.backups.pop(p, None)

    def close(self) -> None:
        self.restore_all()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


def run_tests(ws: Workspace, tests: list, python: str, timeout: float) -> tuple[int, float, str]:
    """(pytest exit code, or -1 on timeout; seconds; last lines of its output)."""
    cmd = [python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, cwd=ws.root, env=ws.env(), capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return -1, time.perf_counter() - t0, f"timed out after {timeout:g} s"
    tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-3:])
    return r.returncode, time.perf_counter() - t0, tail


def check_import(ws: Workspace, python: str) -> None:
    """The copy must be the code the tests import (not the editable install's tree)."""
    if ws.in_place:
        return
    r = subprocess.run([python, "-c", "import surfvar, surfvar.importers, surfvar.plugins; "
                        "print(surfvar.__file__); print(surfvar.importers.__path__[0]); print(surfvar.plugins.__path__[0])"],
                       cwd=ws.root, env=ws.env(), capture_output=True, text=True)
    paths = [Path(p).resolve() for p in r.stdout.split()] if r.returncode == 0 else []
    if len(paths) != 3 or not all(p.is_relative_to(ws.root.resolve()) for p in paths):
        raise SpecError("the copy is not what Python imports (is surfvar installed in another way?): "
                        + (r.stderr.strip().splitlines()[-1] if r.returncode else ", ".join(map(str, paths)))
                        + "; use --in-place")


def table(ms: list[Mutation]) -> str:
    w = max(len(m.name) for m in ms)
    lines = [f"{'mutation':{w}}  result    time  file", f"{'-' * w}  --------  ----  ----"]
    for m in ms:
        lines.append(f"{m.name:{w}}  {m.result:8}  {m.seconds:4.0f}  {m.file}" + (f"  ({m.detail})" if m.detail else ""))
    killed = sum(m.result == "killed" for m in ms)
    survived = sum(m.result == "survived" for m in ms)
    errors = sum(m.result not in ("killed", "survived") for m in ms)
    rate = f"{100 * killed / (killed + survived):.0f} %" if killed + survived else "–"
    lines.append(f"kill rate: {killed} of {killed + survived} ({rate}); {survived} survived, {errors} error(s)")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", type=Path, help="YAML or JSON list of mutations")
    ap.add_argument("--only", action="append", default=[], help="run only the mutation(s) of this name (repeatable)")
    ap.add_argument("--in-place", action="store_true", help="mutate the working tree (backed up, restored)")
    ap.add_argument("--python", default=sys.executable, help="interpreter that runs pytest (default: this one)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run (default 900)")
    ap.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this tool's parent)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON after the table")
    args = ap.parse_args(argv)
    try:
        ms = load_spec(args.spec)
        if args.only:
            unknown = sorted(set(args.only) - {m.name for m in ms})
            if unknown:
                raise SpecError(f"--only: no mutation named {', '.join(unknown)}")
            ms = [m for m in ms if m.name in args.only]
        for m in ms:                        # every find text checked before anything runs
            p = args.root / m.file
            if not p.is_file():
                raise SpecError(f"{m.name}: no file {m.file} in {args.root}")
            mutated(p.read_text(encoding="utf-8"), m)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ws = Workspace(args.root.resolve(), args.in_place)
    atexit.register(ws.close)

    def on_signal(signum, frame):  # noqa: ARG001
        ws.close()
        raise SystemExit(130)

    signal.signal(signal.SIGTERM, on_signal)
    try:
        check_import(ws, args.python)
        selections = []
        for m in ms:
            if m.tests not in selections:
                selections.append(m.tests)
        for sel in selections:
            code, sec, tail = run_tests(ws, sel, args.python, args.timeout)
            print(f"baseline {' '.join(sel)}: exit {code} in {sec:.0f} s", file=sys.stderr)
            if code != 0:
                raise SpecError(f"the baseline of {' '.join(sel)} does not pass on the unmutated code (exit {code}):\n{tail}")
        for m in ms:
            ws.apply(m)
            try:
                code, m.seconds, tail = run_tests(ws, m.tests, args.python, args.timeout)
            finally:
                ws.restore(m)
            m.result = {0: "survived", 1: "killed"}.get(code, "error")
            if m.result == "error":
                m.detail = "timeout" if code == -1 else f"pytest exit {code}"
            print(f"{m.name}: {m.result} ({m.seconds:.0f} s)", file=sys.stderr)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; every file restored", file=sys.stderr)
        return 130
    finally:
        ws.close()
    print(table(ms))
    if args.json:
        print(json.dumps([{"name": m.name, "file": m.file, "result": m.result, "seconds": round(m.seconds, 1),
                           "tests": m.tests} for m in ms], indent=1))
    if any(m.result == "error" for m in ms):
        return 2
    return 1 if any(m.result == "survived" for m in ms) else 0


if __name__ == "__main__":
    sys.exit(main())
