"""``LoadReport``: what a loader or a dataset cache read, skipped and changed, for a human to check."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["LoadReport"]

_NAMES_SHOWN = 5


def _names(names: list[str], limit: int) -> str:
    shown = ", ".join(names[:limit])
    return shown if len(names) <= limit else f"{shown}, ... and {len(names) - limit} more"


@dataclass
class LoadReport:
    """Counts of one pass of a loader over its sources; nothing is ever skipped without an entry here.

    Attributes:
        read: Number of clips yielded.
        skipped: Reason (for example ``"too short (<20 frames)"``) -> names of the skipped files,
            trajectories, episodes or chunk tails, each optionally followed by a detail in parentheses.
        frames: Total number of frames in the yielded clips.
        notes: Reason -> names, for things that were changed without skipping anything (for example npz
            files whose ``action``/``reward`` keys were dropped).
        fixes: Reason -> how to fix it, used in the error raised when nothing usable is left.
        unit: What is counted, for the summary (``"clip"``; a dataset cache counts ``"episode"``).
        ignored: Reason (for example ``"symlink loop"``) -> paths under the root that were found while listing
            it but are not sources and were not read at all (a link back to one of its own parent folders, a
            dangling link, a second link to a folder read elsewhere); not counted in :attr:`num_skipped`.
    """

    read: int = 0
    skipped: dict[str, list[str]] = field(default_factory=dict)
    frames: int = 0
    notes: dict[str, list[str]] = field(default_factory=dict)
    fixes: dict[str, str] = field(default_factory=dict)
    unit: str = "clip"
    ignored: dict[str, list[str]] = field(default_factory=dict)

    @property
    def num_skipped(self) -> int:
        """Total number of skipped entries over all reasons."""
        return sum(len(names) for names in self.skipped.values())

    @property
    def num_ignored(self) -> int:
        """Total number of ignored paths over all reasons."""
        return sum(len(names) for names in self.ignored.values())

    def add_clip(self, num_frames: int) -> None:
        """Count one yielded clip of ``num_frames`` frames."""
        self.read += 1
        self.frames += num_frames

    def skip(self, reason: str, name: str, *, fix: str | None = None) -> None:
        """Record that ``name`` was skipped for ``reason``; ``fix`` says what the user can do about it."""
        self.skipped.setdefault(reason, []).append(name)
        if fix is not None:
            self.fixes.setdefault(reason, fix)

    def ignore(self, reason: str, name: str, *, fix: str | None = None) -> None:
        """Record that the path ``name`` was found while listing but not read, for ``reason``; ``fix``: what to do."""
        self.ignored.setdefault(reason, []).append(name)
        if fix is not None:
            self.fixes.setdefault(reason, fix)

    def note(self, reason: str, name: str) -> None:
        """Record that ``name`` was changed (not skipped) for ``reason``."""
        self.notes.setdefault(reason, []).append(name)

    def summary(self, max_names: int = _NAMES_SHOWN) -> str:
        """One line such as ``read 12 clips (3,410 frames); skipped 2: too short (<20 frames): a.mp4, b.mp4``.

        Args:
            max_names: How many names to list per reason before ``... and N more``.
        """
        parts = [f"read {self.read:,} {self.unit}{'' if self.read == 1 else 's'} ({self.frames:,} frames)"]
        if self.skipped:
            reasons = "; ".join(f"{reason}: {_names(names, max_names)}" for reason, names in self.skipped.items())
            parts.append(f"skipped {self.num_skipped:,}: {reasons}")
        if self.ignored:
            reasons = "; ".join(f"{reason}: {_names(names, max_names)}" for reason, names in self.ignored.items())
            parts.append(f"ignored {self.num_ignored:,}: {reasons}")
        for reason, names in self.notes.items():
            parts.append(f"{reason} ({len(names):,}): {_names(names, max_names)}")
        return "; ".join(parts)

    def fix_hint(self) -> str:
        """The fixes of all reasons that occurred, joined into one sentence (empty when none is known)."""
        reasons = [*self.skipped, *self.ignored]
        return "; ".join(self.fixes[reason] for reason in reasons if reason in self.fixes)
