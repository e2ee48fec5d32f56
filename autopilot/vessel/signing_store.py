"""Where a vessel keeps its signing key and last signing timestamp: ``signing.json`` in its
state directory (``{"version": 1, "key_hex": "...", "timestamp": N}``; ``key_hex`` null when
signing is off), written atomically as the other state files
(:func:`autopilot.vessel.persist.atomic_write_json`; the temporary file is created 0600 and
renamed over, so the key is never readable by others).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from autopilot.mavlink.signing import SigningState
from autopilot.vessel.persist import StateFileError, atomic_write_json, read_json

SIGNING_FILE = "signing.json"


@dataclass(frozen=True, kw_only=True)
class SigningStore:
    """One vessel's ``signing.json`` (in its state directory ``path``)."""

    path: Path

    @property
    def file(self) -> Path:
        return self.path / SIGNING_FILE

    def load(self) -> SigningState | None:
        """The stored state, None without a file; StateFileError (one line) when unusable."""
        data = read_json(self.file)
        if data is None:
            return None
        try:
            return SigningState.from_json(data)
        except ValueError as exc:
            raise StateFileError(f"{self.file}: {exc}") from None

    def save(self, state: SigningState) -> None:
        atomic_write_json(self.file, state.as_json())


@dataclass(kw_only=True)
class MemorySigningStore:
    """The same in memory (tests, an in-process fleet)."""

    state: SigningState | None = None
    saves: list[SigningState] = field(default_factory=list)

    def load(self) -> SigningState | None:
        return self.state

    def save(self, state: SigningState) -> None:
        self.state = state
        self.saves.append(state)
