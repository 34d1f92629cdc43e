"""Finding feeders: the IEEE test feeders by name, the built-in 13-node case, or any ``.dss`` file.

The official OpenDSS test feeders are reference data and are never shipped with jaxvvo. They are
found through the environment variable ``JAXVVO_FEEDERS``, a folder laid out like the OpenDSS
distribution's ``Distrib/IEEETestCases`` (see :data:`KNOWN_FEEDERS`). The IEEE 13-node feeder also
works with no folder at all: :mod:`jaxvvo.grid.ieee13` describes it as a table of its published
figures and generates the OpenDSS commands.

A :class:`Feeder` only says *where* a circuit comes from (the DSS commands that compile it); the
OpenDSS engine itself lives in :mod:`jaxvvo.grid.opendss`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "FEEDERS_ENV",
    "KNOWN_FEEDERS",
    "Feeder",
    "FeederNotFoundError",
    "feeders_folder",
    "resolve_feeder",
]

FEEDERS_ENV = "JAXVVO_FEEDERS"

#: Feeder name -> master file, relative to the ``JAXVVO_FEEDERS`` folder.
KNOWN_FEEDERS: dict[str, str] = {
    "ieee13": "13Bus/IEEE13Nodeckt.dss",
    "ieee123": "123Bus/IEEE123Master.dss",
    "ieee8500": "8500-Node/Master.dss",
}

_BUILTIN = "builtin:ieee13"

_HOW_TO_GET = (
    "The official IEEE test feeders ship with OpenDSS (EPRI, BSD licence): copy the folder "
    "'Distrib/IEEETestCases' of https://sourceforge.net/p/electricdss/code/HEAD/tree/trunk/ "
    "(or of the OpenDSS installer) somewhere, so that it holds "
    + ", ".join(sorted(KNOWN_FEEDERS.values()))
    + f", and point the environment variable {FEEDERS_ENV} at it. "
    "The IEEE 13-node case also works without it as 'builtin:ieee13'."
)


class FeederNotFoundError(FileNotFoundError):
    """A feeder name or path that does not lead to a master ``.dss`` file."""


@dataclass(frozen=True)
class Feeder:
    """Where a circuit comes from.

    Attributes:
      name: short name (``ieee13``, ``ieee123``, ``ieee8500``, or the master file's stem).
      master: absolute path of the master ``.dss`` file; ``None`` for the built-in description.
    """

    name: str
    master: Path | None

    @property
    def builtin(self) -> bool:
        return self.master is None

    @property
    def label(self) -> str:
        """Human-readable origin, for messages and reports."""
        return "built-in IEEE 13-node table" if self.master is None else str(self.master)

    def commands(self) -> tuple[str, ...]:
        """DSS commands that define the circuit in a fresh engine (``Clear`` first).

        A master file is read with ``Redirect``, not ``Compile``: both resolve the file's own
        includes against its folder, but ``Compile`` also makes that folder OpenDSS's output
        folder for the rest of the session, where a feeder's own output files (a
        ``RegControl`` with ``debugtrace=yes``) would be written. ``Redirect`` keeps the
        output folder the engine chose (:func:`jaxvvo.grid.opendss.new_engine`: a temporary
        one of its own).
        """
        if self.master is None:
            from jaxvvo.grid.ieee13 import dss_commands

            return ("Clear", *dss_commands())
        return ("Clear", f'Redirect "{self.master}"')


def feeders_folder() -> Path | None:
    """The folder named by ``JAXVVO_FEEDERS``, or ``None`` when the variable is unset or empty."""
    value = os.environ.get(FEEDERS_ENV, "").strip()
    return Path(value).expanduser().resolve() if value else None


def resolve_feeder(spec: str | os.PathLike[str]) -> Feeder:
    """Turn a feeder name or a path into a :class:`Feeder`.

    Args:
      spec: ``ieee13``, ``ieee123``, ``ieee8500`` (looked up under ``JAXVVO_FEEDERS``),
        ``builtin:ieee13`` (always the built-in table), or a path to a ``.dss`` master file.
        ``ieee13`` uses the official file when ``JAXVVO_FEEDERS`` holds it and the built-in
        table otherwise; the two give the same OpenDSS voltages to 1e-8 pu.

    Raises:
      FeederNotFoundError: naming every place that was looked at and how to get the feeders.
    """
    text = os.fspath(spec).strip()
    key = text.lower()
    if key == _BUILTIN:
        return Feeder(name="ieee13", master=None)
    if key in KNOWN_FEEDERS:
        folder = feeders_folder()
        if folder is not None:
            master = folder / KNOWN_FEEDERS[key]
            if master.is_file():
                return Feeder(name=key, master=master)
        if key == "ieee13":
            return Feeder(name="ieee13", master=None)
        if folder is None:
            raise FeederNotFoundError(
                f"feeder {text!r}: the environment variable {FEEDERS_ENV} is not set, so there is "
                f"no folder to look for {KNOWN_FEEDERS[key]} in. {_HOW_TO_GET}"
            )
        where = "does not exist" if not folder.is_dir() else f"has no {KNOWN_FEEDERS[key]}"
        raise FeederNotFoundError(
            f"feeder {text!r}: looked for {folder / KNOWN_FEEDERS[key]}, but "
            f"{FEEDERS_ENV}={folder} {where}. {_HOW_TO_GET}"
        )
    path = Path(text).expanduser()
    if path.suffix.lower() != ".dss":
        known = ", ".join([*KNOWN_FEEDERS, _BUILTIN])
        raise FeederNotFoundError(
            f"feeder {text!r} is neither a known feeder ({known}) nor a path to a .dss master file"
        )
    if not path.is_file():
        raise FeederNotFoundError(f"feeder master file {path.resolve()} does not exist")
    stem = path.stem.lower()
    return Feeder(name=stem, master=path.resolve())
