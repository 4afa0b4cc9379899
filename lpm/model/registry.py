"""Where effects come from: the library, the entry-point group ``lpm.effects`` of installed
distributions, and users' Python files (``--effects-from FILE``).

A ``model.json`` names its effects; for every effect that is not the library's it also records
where the effect came from (:func:`effect_source`: the entry point, or the file that defines
its class), so that loading it where the effect is unknown says exactly what to pass or install
(:func:`missing_effect_problem`). A recorded file is never run by loading a model: its effects
come in only through ``--effects-from``.

An installed distribution offers an effect by an entry point in the group ``lpm.effects`` whose
name is the effect's ``name`` and whose object is its class, e.g.
in ``pyproject.toml``::

    [project.entry-points."lpm.effects"]
    series_spring_damper = "my_package.effects:SeriesSpringDamper"
"""

from __future__ import annotations

import importlib.util
import inspect
import sys
import zlib
from collections.abc import Iterable
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

from lpm.errors import LpmInputError
from lpm.model.effects import EFFECTS, Effect

ENTRY_POINT_GROUP = "lpm.effects"
USER_MODULE_PREFIX = "lpm_user_effects_"

# Modules of user effects loaded by load_effects, by module name: their files. Worker
# processes load the same files again to unpickle the effects.
_USER_FILES: dict[str, str] = {}
# Effect classes offered by entry points (as last scanned): how each is named there.
_ENTRY_POINTS: dict[type, dict[str, str]] = {}


def load_effects(path: str | Path) -> list[Effect]:
    """Every :class:`lpm.model.effects.Effect` subclass defined in a Python file, instantiated.

    Raises
    ------
    LpmInputError
        For a missing or unreadable file, an error while running it, no effect in it, or an
        effect whose name is not an identifier or is already the library's.
    """
    path = Path(path)
    source = f"--effects-from {path}"
    if not path.is_file():
        raise LpmInputError(source, "no such file")
    module_name = f"{USER_MODULE_PREFIX}{zlib.crc32(str(path.resolve()).encode()):08x}"
    if module_name in sys.modules:
        return _effects_of(sys.modules[module_name], source)
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise LpmInputError(source, "not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # registered so that pickled effects find their class
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # a user's module may fail in any way: report it in one line
        del sys.modules[module_name]
        raise LpmInputError(source, f"running it failed: {type(exc).__name__}: {exc}") from None
    _USER_FILES[module_name] = str(path.resolve())
    return _effects_of(module, source)


def _effects_of(module, source: str) -> list[Effect]:
    """The effects a loaded user module defines, checked."""
    found = [
        value()
        for value in vars(module).values()
        if isinstance(value, type)
        and issubclass(value, Effect)
        and value is not Effect
        and value.__module__ == module.__name__
    ]
    if not found:
        raise LpmInputError(source, "defines no subclass of lpm.Effect")
    for effect in found:
        if not effect.name.isidentifier():
            raise LpmInputError(source, f"{type(effect).__name__}.name must be an identifier")
        if effect.name in EFFECTS:
            raise LpmInputError(source, f"effect {effect.name!r} is already in the library")
    return found


def user_effect_files(effects: Iterable[Effect]) -> list[str]:
    """The files (loaded by :func:`load_effects`) that define some of these effects."""
    return sorted(
        {_USER_FILES[type(e).__module__] for e in effects if type(e).__module__ in _USER_FILES}
    )


def _describe(point: EntryPoint) -> str:
    distribution = point.dist.name if point.dist is not None else "an unknown distribution"
    return f"entry point {point.name} = {point.value} ({ENTRY_POINT_GROUP}, {distribution})"


def entry_point_effects() -> dict[str, Effect]:
    """The effects installed distributions offer in the group ``lpm.effects``, by name.

    Raises
    ------
    LpmInputError
        For an entry point that cannot be loaded, is not an Effect subclass, is named other
        than its effect, or names a library effect (naming the entry point and distribution).
    """
    found: dict[str, Effect] = {}
    for point in entry_points(group=ENTRY_POINT_GROUP):
        where = _describe(point)
        try:
            value = point.load()
        except Exception as exc:  # an installed plug-in may fail in any way: one line
            raise LpmInputError(where, f"loading it failed: {type(exc).__name__}: {exc}") from None
        if not (isinstance(value, type) and issubclass(value, Effect) and value is not Effect):
            raise LpmInputError(where, "is not a subclass of lpm.Effect")
        effect = value()
        if effect.name != point.name:
            raise LpmInputError(where, f"names the effect {effect.name!r}, not {point.name!r}")
        if point.name in EFFECTS:
            raise LpmInputError(where, f"effect {point.name!r} is already in the library")
        found[point.name] = effect
        distribution = point.dist.name if point.dist is not None else ""
        _ENTRY_POINTS[value] = {
            "entry_point": f"{point.name} = {point.value}",
            "distribution": distribution,
        }
    return found


def known_effects(extra: Iterable[Effect] = ()) -> dict[str, Effect]:
    """The library's effects, the installed entry points' and ``extra`` ones (from files), by
    name.

    Raises
    ------
    LpmInputError
        For an entry point that cannot be used (:func:`entry_point_effects`), or an extra effect
        whose name an entry point already has.
    """
    known = {**EFFECTS, **entry_point_effects()}
    for effect in extra:
        if effect.name in known and known[effect.name] != effect:
            files = user_effect_files([effect])
            where = f"--effects-from {files[0]}" if files else type(effect).__module__
            offered = effect_source(known[effect.name]) or {}
            if "entry_point" in offered:
                by = f"the {offered['entry_point']} entry point"
            elif "file" in offered:
                by = f"--effects-from {offered['file']}"
            else:
                by = "the library"
            raise LpmInputError(where, f"effect {effect.name!r} is already offered by {by}")
        known[effect.name] = effect
    return known


def effect_source(effect: Effect) -> dict[str, str] | None:
    """Where a non-library effect came from, as ``model.json`` records it: its entry point
    (``entry_point``, ``distribution``) or the file that defines its class (``file``); None for
    the library's."""
    if EFFECTS.get(effect.name) == effect:
        return None
    cls = type(effect)
    if cls not in _ENTRY_POINTS and cls.__module__ not in _USER_FILES:
        entry_point_effects()  # a class of an installed plug-in imported directly
    if cls in _ENTRY_POINTS:
        return dict(_ENTRY_POINTS[cls])
    if cls.__module__ in _USER_FILES:
        return {"file": _USER_FILES[cls.__module__]}
    try:
        return {"file": str(Path(inspect.getfile(cls)).resolve())}
    except (TypeError, OSError):  # defined interactively: no file to name
        return {"file": f"(no file: class {cls.__qualname__} of module {cls.__module__})"}


def missing_effect_problem(name: str, source: object) -> str:
    """What to say when a model names an effect that is not known here: what to pass or
    install, from the source ``model.json`` recorded (``source``, possibly missing)."""
    if isinstance(source, dict) and "entry_point" in source:
        distribution = source.get("distribution") or "the distribution that offered it"
        return (
            f"effect {name!r} came from the {ENTRY_POINT_GROUP} entry point "
            f"{source['entry_point']}: install {distribution}"
        )
    if isinstance(source, dict) and "file" in source:
        return f"effect {name!r} came from {source['file']}: pass --effects-from {source['file']}"
    return (
        f"unknown effect {name!r} (known: {', '.join(EFFECTS)}); pass --effects-from the file "
        f"that defines it, or install the distribution offering it as an {ENTRY_POINT_GROUP} "
        "entry point"
    )
