"""``walk_tree``: the folders and files under a loader's root, following symlinked folders once, never in a loop.

``os.walk`` and ``Path.rglob`` do not follow symlinked folders, so a dataset linked in from another disk would be
left out without a word; following links naively never ends on a link back to a parent (``root/a/loop -> ..``).
``walk_tree`` follows every symlinked folder whose real folder it has not listed yet, and names everything it does
not read: links back to one of their own parent folders (and links that resolve to themselves) as ``"symlink
loop"``, second paths to a folder listed elsewhere, dangling links and folders it may not open. Real folders are
listed before the targets of links, so a folder that is both inside the root and linked to keeps its own path.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["ALIAS", "BROKEN_LINK", "SYMLINK_LOOP", "UNREADABLE_FOLDER", "TreeListing", "walk_tree"]

SYMLINK_LOOP = "symlink loop"
ALIAS = "folder already listed under another path"
BROKEN_LINK = "broken symlink"
UNREADABLE_FOLDER = "unreadable folder"

_FIXES = {
    SYMLINK_LOOP: (
        "remove the looping links or point them at a folder that is not one of their own parents (following "
        "them would list the same files forever)"
    ),
    ALIAS: "nothing to do: each folder is read once (remove the extra link to silence this)",
    BROKEN_LINK: "restore the targets of the broken links or delete the links",
    UNREADABLE_FOLDER: "make the folders readable (chmod) or move them out of the root",
}


@dataclass
class TreeListing:
    """What :func:`walk_tree` found.

    Attributes:
        folders: ``(folder, file names)`` for every folder listed, the folder as reached from the root (through
            links, not resolved); file names are those of the regular files and links to files that the caller
            wants.
        problems: ``(reason, path relative to the root, fix)`` for every path that was not listed.
    """

    folders: list[tuple[Path, list[str]]] = field(default_factory=list)
    problems: list[tuple[str, str, str]] = field(default_factory=list)

    def files(self, keep: Callable[[Path], bool] = lambda path: True) -> list[Path]:
        """The paths of all listed files that ``keep`` accepts."""
        return [folder / name for folder, names in self.folders for name in names if keep(folder / name)]


class _Walk:
    """One walk: a stack of real folders to list, and the symlinked folders to look at once those are done."""

    def __init__(self, root: Path, wanted: Callable[[str], bool], files_in: Callable[[Path], bool]) -> None:
        self.root = root
        self.wanted = wanted
        self.files_in = files_in
        self.listing = TreeListing()
        real_root = os.path.realpath(root)
        self.visited = {real_root}
        self.folders: list[tuple[Path, tuple[str, ...]]] = [(root, (real_root,))]
        self.links: list[tuple[Path, tuple[str, ...]]] = []

    def run(self) -> TreeListing:
        while self.folders or self.links:
            if self.folders:
                self._list(*self.folders.pop())
            else:
                self._follow(*self.links.pop())
        self.listing.problems.sort(key=lambda problem: problem[1])
        return self.listing

    def _name(self, path: Path) -> str:
        try:
            return path.relative_to(self.root).as_posix() or "."
        except ValueError:
            return str(path)

    def _problem(self, reason: str, path: Path, detail: str = "") -> None:
        name = self._name(path) + (f" ({detail})" if detail else "")
        self.listing.problems.append((reason, name, _FIXES[reason]))

    def _link_detail(self, path: Path) -> str:
        try:
            return f"-> {os.readlink(path)}"
        except OSError:
            return ""

    def _list(self, folder: Path, chain: tuple[str, ...]) -> None:
        """List ``folder``: record its files, queue its real sub-folders and its symlinked ones."""
        try:
            with os.scandir(folder) as scan:
                entries = sorted(scan, key=lambda entry: entry.name, reverse=True)
        except OSError as error:
            self._problem(UNREADABLE_FOLDER, folder, error.strerror or type(error).__name__)
            return
        files = []
        keep_files = self.files_in(folder)
        for entry in entries:
            path = Path(entry.path)
            try:
                is_dir, is_link = entry.is_dir(), entry.is_symlink()
            except OSError as error:
                if error.errno == errno.ELOOP:  # a link that resolves to itself
                    self._problem(SYMLINK_LOOP, path, self._link_detail(path))
                continue
            if is_dir and is_link:
                self.links.append((path, chain))
            elif is_dir:
                real = os.path.realpath(path)
                if real in self.visited:  # a bind mount or a folder first reached through a link
                    self._problem(ALIAS, path, f"same folder as {real}")
                else:
                    self.visited.add(real)
                    self.folders.append((path, (*chain, real)))
            elif not (keep_files and self.wanted(entry.name)):
                continue
            elif entry.is_file():
                files.append(entry.name)
            elif is_link:
                self._problem(BROKEN_LINK, path, self._link_detail(path))
        self.listing.folders.append((folder, sorted(files)))

    def _follow(self, link: Path, chain: tuple[str, ...]) -> None:
        """Queue the target of a symlinked folder unless it is a parent of the link or was listed already."""
        real = os.path.realpath(link)
        detail = self._link_detail(link)
        if real in chain:
            self._problem(SYMLINK_LOOP, link, detail)
        elif real in self.visited:
            self._problem(ALIAS, link, detail)
        else:
            self.visited.add(real)
            self.folders.append((link, (*chain, real)))


def walk_tree(
    root: str | Path,
    *,
    wanted: Callable[[str], bool] = lambda name: True,
    files_in: Callable[[Path], bool] = lambda folder: True,
) -> TreeListing:
    """List every folder under ``root`` (``root`` included), following symlinked folders once.

    Args:
        root: The folder to list.
        wanted: Which file names matter to the caller: only those are kept, and a dangling link is reported only
            when its name is wanted.
        files_in: Which folders' files matter (all by default); the others are still searched for sub-folders.

    Returns:
        The folders with their files, and the paths not listed with the reason and the fix (see the module
        docstring); never loops, and never raises for what it finds below ``root``.
    """
    return _Walk(Path(root), wanted, files_in).run()
