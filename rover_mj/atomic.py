"""Files that are never seen half-written: written beside, then renamed over."""

from __future__ import annotations

from pathlib import Path


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through ``path.part`` and an atomic rename."""
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text)
    tmp.replace(path)


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through ``path.part`` and an atomic rename."""
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    tmp.replace(path)


def output_folder(path: Path, key: str = "--out") -> Path:
    """``path`` as an output folder, made if missing; refused (InputError, one line) when it is
    a file or cannot be written."""
    import os

    from .errors import InputError

    if path.exists() and not path.is_dir():
        raise InputError("<cli>", key, f"{path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("<cli>", key, f"cannot make {path}: {exc.strerror or exc}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError("<cli>", key, f"{path} is not writable")
    return path


def output_parent(path: Path, key: str) -> Path:
    """``path`` as a file to write: its folder must exist and be writable (InputError)."""
    import os

    from .errors import InputError

    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("<cli>", key, f"no such folder: {parent}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError("<cli>", key, f"{parent} is not writable")
    if path.is_dir():
        raise InputError("<cli>", key, f"{path} is a folder")
    return path


class FolderLock:
    """An exclusive lock on an output folder (``.rover_mj.lock`` in it, flock), held while a
    run or a sweep driver writes there: a second one is refused in one line naming the
    holder, instead of both writing the same files. Released on close or process exit."""

    NAME = ".rover_mj.lock"

    def __init__(self, folder: Path, key: str = "--out") -> None:
        import fcntl
        import os

        from .errors import InputError

        self.path = folder / self.NAME
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(self._fd)
            raise InputError("<cli>", key, f"{folder} is in use by another rover-mj "
                             f"(pid {holder}): choose another --out or wait") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, str(os.getpid()).encode(), 0)

    def close(self) -> None:
        import os

        if self._fd >= 0:
            os.close(self._fd)  # (closing releases the flock)
            self._fd = -1

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
