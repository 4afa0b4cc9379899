"""Atomic file writing: outputs appear whole or not at all, a command's outputs together."""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from lpm.errors import LpmInputError


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp_path)`` and move the result onto ``path`` in one step.

    The temporary file lives in the target's folder so the final rename is atomic.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes the file private; give it the usual mode
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write text to ``path`` atomically."""
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def atomic_write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


MANIFEST = ".lpm-outputs.json"


def _writable_base(target: Path, option: str) -> Path:
    """The existing folder a target will be created in, checked writable."""
    where = f"{option} {target}"
    if target.exists() and not target.is_dir():
        raise LpmInputError(where, "exists and is not a folder")
    base = target if target.exists() else target.parent
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        raise LpmInputError(where, f"goes through {base}, which is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise LpmInputError(where, f"{base} is not writable")
    return base


@contextmanager
def staged_outputs(
    target: str | Path,
    *,
    option: str = "--out",
    replace_previous: bool = True,
    inputs: Iterable[str | Path] = (),
) -> Iterator[Path]:
    """Write a command's outputs into a fresh folder and move them into ``target`` at the end.

    The target is checked writable on entry, before any work. The body writes its files into
    the yielded temporary folder (beside the target, on the same file system); when it ends
    without an exception the files move into ``target`` (created if needed), and otherwise
    nothing is left behind. With ``replace_previous`` the files a previous run wrote into
    ``target`` (listed in its ``.lpm-outputs.json``) are removed first, so the folder never
    mixes two runs; other files in it are left alone. An interrupt during the final move is
    held until the move is done. Before anything moves, the outputs (and the previous outputs
    to remove) are compared with ``inputs``, the command's input files and folders, by
    resolved path: an output that would replace an input, a folder holding one, or a file
    inside an input folder is refused, and nothing is changed. ``inputs`` is read then, when
    the outputs are moved, so a command may add inputs it learns of while working (the tests a
    model names).

    Raises
    ------
    LpmInputError
        When ``target`` cannot be written, or an output would replace an input (named with
        ``option``).
    """
    target = Path(target)
    base = _writable_base(target, option)
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.lpm-", dir=base))
    except OSError as exc:
        raise LpmInputError(f"{option} {target}", f"cannot write there ({exc.strerror})") from None
    try:
        yield staging
        sources = [Path(path) for path in inputs]
        _refuse_overwriting_inputs(staging, target, replace_previous, sources, option)
        with _interrupts_held():
            _commit(staging, target, replace_previous)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _refuse_overwriting_inputs(
    staging: Path, target: Path, replace_previous: bool, inputs: list[Path], option: str
) -> None:
    """Raise when an output (or a previous output to remove) would replace one of ``inputs``."""
    written = {entry.name for entry in staging.iterdir()}
    removed = set(_previous_outputs(target)) - written if replace_previous else set()
    sources = [(path, path.resolve()) for path in inputs]
    for name in sorted(written | removed):
        destination = (target / name).resolve()
        for given, source in sources:
            inside_input = destination.is_relative_to(source) and destination.exists()
            if destination == source or source.is_relative_to(destination) or inside_input:
                action = (
                    f"writing {name} there would replace"
                    if name in written
                    else f"removing the previous run's {name} there would delete"
                )
                raise LpmInputError(
                    f"{option} {target}", f"{action} the input {given}; choose another output"
                )


def _commit(staging: Path, target: Path, replace_previous: bool) -> None:
    names = sorted(entry.name for entry in staging.iterdir())
    target.mkdir(parents=True, exist_ok=True)
    if replace_previous:
        for name in set(_previous_outputs(target)) - set(names):
            old = target / name
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old)
            else:
                old.unlink(missing_ok=True)
    for name in names:
        destination = target / name
        if destination.is_dir() and not destination.is_symlink():
            shutil.rmtree(destination)
        os.replace(staging / name, destination)
    if replace_previous:
        atomic_write_json(target / MANIFEST, {"written_by": "lpm", "outputs": names})


def _previous_outputs(target: Path) -> list[str]:
    """The names a previous run listed in the manifest (only plain names inside ``target``)."""
    try:
        data = json.loads((target / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    outputs = data.get("outputs", []) if isinstance(data, dict) else []
    return [
        name
        for name in outputs
        if isinstance(name, str) and name and Path(name).name == name and name != MANIFEST
    ]


@contextmanager
def _interrupts_held() -> Iterator[None]:
    """Delay SIGINT until the block is done (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda number, _frame: received.append(number))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if received:
        raise KeyboardInterrupt
