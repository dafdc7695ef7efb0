"""Users' Python files — a mission's, a behavior's: made known by name, matched by hash, loaded once a process.

A process knows a user's file only because its own command line (or its own Python
code) gave it: ``--mission FILE``, ``--behavior FILE``. From then on the file's
*name* (its stem) stands for it, in this process and in a run's description, which
carries each file's name and SHA-256 so that every process of the run checks its
own copy against it (:func:`check_own_copy`). No file is ever loaded because a
message named it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import traceback
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

from swarm.errors import SwarmError

KINDS = ("mission", "behavior")
# The files beside a kind's Python file that belong to it (read with it, hashed with it): a mission's constants.
COMPANIONS: dict[str, tuple[str, ...]] = {"mission": (".toml",), "behavior": ()}
_GIVEN: dict[str, dict[str, Path]] = {kind: {} for kind in KINDS}  # by kind, then name (the file's stem)
_LOADED: dict[Path, ModuleType] = {}
T = TypeVar("T")


def use(kind: str, ref: str, shipped: tuple[str, ...]) -> str:
    """Make the ``kind`` file ``ref`` known, by its name (the file's stem), and return that name. It must be a
    ``.py`` file with its companions beside it (:data:`COMPANIONS`), named by a Python identifier that is none of
    the ``shipped`` ones, and no other file of the same kind may be known by that name."""
    path = Path(ref).resolve()
    name = path.stem
    if not path.is_file():
        raise SwarmError(f"{kind} file {ref}: no such file")
    for suffix in COMPANIONS[kind]:
        if not path.with_suffix(suffix).is_file():
            raise SwarmError(f"{kind} file {ref}: its constants belong in {name}{suffix} beside it, which is missing")
    if name in shipped or not name.isidentifier():
        raise SwarmError(f"{kind} file {ref}: '{name}' cannot name a {kind} (a shipped one's, or not a Python name)")
    known = _GIVEN[kind].setdefault(name, path)
    if known != path:
        raise SwarmError(f"{kind} file {ref}: another file already defines {kind} '{name}' ({known})")
    return name


def file_of(kind: str, name: str) -> Path | None:
    """The Python file the user's ``kind`` called ``name`` is defined in (None: a shipped one, or unknown)."""
    return _GIVEN[kind].get(name)


def given(kind: str) -> tuple[str, ...]:
    """The names of the ``kind`` files known so far, in the order they were given."""
    return tuple(_GIVEN[kind])


def digest(kind: str, name: str) -> str:
    """The SHA-256 of a user's ``kind`` file: its Python file's bytes, then its companions'."""
    path = file_of(kind, name)
    if path is None:
        raise ValueError(f"{kind} {name!r} is not from a file")
    hashed = hashlib.sha256()
    for part in (path, *(path.with_suffix(s) for s in COMPANIONS[kind])):
        hashed.update(part.read_bytes())
    return hashed.hexdigest()


def module(kind: str, name: str) -> ModuleType:
    """The module of the user's ``kind`` file called ``name``, executed once in this process; an exception of its
    code is one line naming the file (:func:`calling`)."""
    path = file_of(kind, name)
    if path is None:
        raise ValueError(f"{kind} {name!r} is not from a file")
    found = _LOADED.get(path)
    if found is not None:
        return found
    spec = importlib.util.spec_from_file_location(f"swarm_{kind}_{name}", path)
    assert spec is not None and spec.loader is not None  # a .py file that exists (use checked)
    loaded = importlib.util.module_from_spec(spec)
    calling(kind, name, spec.loader.exec_module, loaded)
    _LOADED[path] = loaded
    return loaded


def calling(kind: str, name: str, code: Callable[..., T], *args: Any) -> T:
    """``code(*args)``, a user's code from the ``kind`` file called ``name``: an exception it raises is one line
    naming the file and the line (a :class:`SwarmError` is the command's own bound, and passes as it is)."""
    try:
        return code(*args)
    except SwarmError:
        raise
    except Exception as exc:
        line = traceback.extract_tb(exc.__traceback__)[-1].lineno
        raise SwarmError(f"{kind} file {file_of(kind, name)}: {type(exc).__name__}: {exc} (line {line})") from None


def check_own_copy(kind: str, name: str, file: str, wanted: str) -> None:
    """A run whose ``kind`` called ``name`` comes from a user's ``file`` (its SHA-256 ``wanted``): this process must
    have been given its own copy (``--<kind> FILE``), with the same contents. No code is ever loaded because a
    message named it: a run's description names the file and its hash only to be matched."""
    here = file_of(kind, name)
    if here is None:
        raise SwarmError(
            f"the run's {kind} '{name}' comes from {file} (sha256 {wanted[:12]}…): give this process its own copy "
            f"with --{kind} FILE (no file is loaded because the network names it)"
        )
    mine = digest(kind, name)
    if mine != wanted:
        raise SwarmError(
            f"--{kind} {here} is not the run's {file}: their contents differ (sha256 {mine[:12]}… here, "
            f"{wanted[:12]}… in the run)"
        )
