"""Reading files that may come from anyone (a run folder, a sweep folder, a ``--config``): only
regular files, never blocking, of bounded size, and YAML without aliases.

A named pipe opened for reading blocks until a writer appears, so a FIFO planted as
``config.yaml`` would hang every command; a YAML alias expands without limit (591 bytes can
hold gigabytes). Both are refused here with a ValueError naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml

MAX_BYTES = 1 << 20  # a resolved config.yaml is ~3 KB; a sweep.yaml less
MAX_DEPTH = 32  # config.yaml nests 2 levels (sections, lists)


def read_regular(path: Path, max_bytes: int = MAX_BYTES) -> str:
    """The text of ``path``, which must be a regular file (not a link, pipe or device) of at
    most ``max_bytes``; ValueError naming what it is otherwise. Never blocks."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
    except OSError as err:
        if path.is_symlink():
            raise ValueError(f"{path} is a symbolic link: refusing to read through it") from None
        raise ValueError(f"{path} cannot be read: {err.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        mode = os.fstat(fh.fileno()).st_mode
        if not stat.S_ISREG(mode):
            raise ValueError(f"{path} is not a regular file (a pipe, device or socket): refusing to read it")
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{path} is larger than {max_bytes} bytes: not a file this toolkit wrote")
    try:
        return data.decode()
    except UnicodeDecodeError:
        raise ValueError(f"{path} is not text (UTF-8)") from None


class _NoAliasLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing aliases (``*name``) and deep nesting."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise yaml.YAMLError(f"an alias (*) at line {mark.line + 1}: aliases are not allowed here")
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.YAMLError(f"nested deeper than {MAX_DEPTH} levels")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


# YAML 1.1 (PyYAML 6) reads 1e-4 and 1.5e3 (no dot, or no exponent sign) as strings; YAML 1.2 and every
# user read it as a number: the learning rate of an edited --print-config file.
_NoAliasLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"))


def load_yaml_text(text: str) -> Any:
    """``yaml.safe_load`` without aliases or deep nesting (yaml.YAMLError otherwise)."""
    return yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506 - a SafeLoader subclass


def load_yaml_file(path: Path) -> Any:
    """A YAML file from anyone: :func:`read_regular`, then :func:`load_yaml_text`;
    ValueError naming the file for anything refused or malformed."""
    text = read_regular(path)
    try:
        return load_yaml_text(text)
    except yaml.YAMLError as err:
        raise ValueError(f"{path} is not valid YAML here: {err}") from None


class UnsafeWrite(OSError):
    """A write refused because a link or a non-folder stands where it would go."""


def _open_dir(root: Path, parts: tuple[str, ...]) -> int:
    """A descriptor of ``root/parts...``, each component opened without following a link
    (made where missing); :class:`UnsafeWrite` naming it if one is a link or not a folder."""
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(root, flags)
    except OSError:
        if Path(root).is_symlink() or (Path(root).exists() and not Path(root).is_dir()):
            raise UnsafeWrite(f"{root} is a link or not a folder: refusing to write through it") from None
        raise
    try:
        for part in parts:
            try:
                os.mkdir(part, 0o755, dir_fd=fd)
            except FileExistsError:
                pass
            try:
                child = os.open(part, flags, dir_fd=fd)
            except OSError as err:
                raise UnsafeWrite(f"{Path(root, *parts)}: {part} is a link or not a folder ({err.strerror}): "
                                  "refusing to write through it") from None
            os.close(fd)
            fd = child
        return fd
    except BaseException:
        os.close(fd)
        raise


def _write_all(fd: int, payload: bytes) -> None:
    view = memoryview(payload)
    while view:
        view = view[os.write(fd, view):]


def open_folder(root: Path, relative: str | Path) -> int:
    """A descriptor of the folder ``root/relative`` (made where missing), no component followed
    through a link; :class:`UnsafeWrite` naming it otherwise. The caller closes it."""
    return _open_dir(Path(root), Path(relative).parts)


def open_for_append(root: Path, relative: str | Path) -> int:
    """A descriptor appending to ``root/relative`` (made where missing), opened as
    :func:`write_inside` writes: no component followed through a link, and only a regular file
    with one name (a log, ``progress.csv``); :class:`UnsafeWrite` otherwise."""
    rel = Path(relative)
    fd = _open_dir(Path(root), rel.parts[:-1])
    try:
        try:
            out = os.open(rel.name, os.O_WRONLY | os.O_CREAT | os.O_APPEND | getattr(os, "O_NOFOLLOW", 0),
                          0o644, dir_fd=fd)
        except OSError as err:
            if err.errno != errno.ELOOP:
                raise
            raise UnsafeWrite(f"{Path(root, rel)} is a link: refusing to append through it") from None
    finally:
        os.close(fd)
    info = os.fstat(out)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink > 1:
        os.close(out)
        raise UnsafeWrite(f"{Path(root, rel)} is not a regular file with one name: refusing to append to it")
    return out


def write_inside(root: Path, relative: str | Path, data: str | bytes, append: bool = False) -> Path:
    """Write ``data`` to ``root/relative`` so that it stays inside ``root`` at the moment of the
    write: no component is followed through a link, and the file is replaced atomically (a
    new file renamed over the old name, which replaces a planted link or hard link instead of
    writing through it); ``append`` adds to the file, refusing one that is a link or has
    another name. ``root`` itself is the caller's (checked when the command starts)."""
    rel = Path(relative)
    payload = data.encode() if isinstance(data, str) else data
    if append:
        out = open_for_append(root, rel)
        try:
            _write_all(out, payload)
        finally:
            os.close(out)
        return Path(root) / rel
    fd = _open_dir(Path(root), rel.parts[:-1])
    name, tmp = rel.name, f".{rel.name}.tmp{os.getpid()}"
    try:
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
        out = os.open(tmp, flags, 0o644, dir_fd=fd)
        try:
            try:
                _write_all(out, payload)
            finally:
                os.close(out)
            os.rename(tmp, name, src_dir_fd=fd, dst_dir_fd=fd)
        except BaseException:  # a full disk, a kill: the old file stays, no half-written one
            with contextlib.suppress(OSError):
                os.unlink(tmp, dir_fd=fd)
            raise
    finally:
        os.close(fd)
    return Path(root) / rel
