"""Crash-safe writes of the artist's files (takes as .npy and .bvh, rig presets).

A file written in place is destroyed first: a full disk or a kill during the write leaves a
truncated file under the final name, and the previous take is gone. Here the bytes go to a hidden
temporary file in the same folder, are flushed to the disk (os.fsync), and only then renamed over
the target (os.replace, atomic on POSIX and Windows). Readers see the old file or the new one.
No Blender import: the headless CLI and the tests use it outside Blender too.
"""

import io
import os
import secrets


def temp_path(path):
    """The hidden temporary name beside `path` (also what tests look for as debris)."""
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(folder, f".{name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")


def sweep_stale(path):
    """Removes temporary files of `path` left by writers that were killed (their process is
    gone), so a crash leaves no lasting debris. POSIX only: Windows has no harmless liveness
    probe (os.kill(pid, 0) would send CTRL_C_EVENT there)."""
    if os.name != "posix":
        return
    folder, name = os.path.split(os.path.abspath(path))
    prefix = f".{name}."
    try:
        entries = os.listdir(folder)
    except OSError:
        return
    for entry in entries:
        if not (entry.startswith(prefix) and entry.endswith(".tmp")):
            continue
        pid = entry[len(prefix) :].split("-", 1)[0]
        if not pid.isdigit() or int(pid) in (0, os.getpid()):
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            try:
                os.unlink(os.path.join(folder, entry))
            except OSError:
                pass
        except OSError:
            pass  # alive but not ours (EPERM): keep it


def write_bytes(path, data):
    """Replaces `path` with `data` (bytes). An existing file keeps its permission bits; a new one
    gets the usual ones (0666 less the umask). Raises OSError; the temporary file is removed."""
    path = os.path.abspath(path)
    sweep_stale(path)
    tmp = temp_path(path)
    try:
        mode = os.stat(path).st_mode & 0o7777
    except FileNotFoundError:
        mode = None
    # O_EXCL: never follow a planted link; 0o666: the umask applies, unlike tempfile.mkstemp's 0600.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            if mode is not None and hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _sync_folder(os.path.dirname(path))


def write_text(path, text):
    """write_bytes for text, as UTF-8."""
    write_bytes(path, text.encode("utf-8"))


def save_npy(path, array):
    """numpy.save, atomically (exactly the bytes numpy.save writes)."""
    import numpy as np

    buf = io.BytesIO()
    np.save(buf, array)
    write_bytes(path, buf.getvalue())


def check_writable_folder(path, what):
    """Raises OSError (with a message naming `what`) unless a file can be created beside `path`.
    A probe file is created and removed: os.access misses read-only mounts and ACLs."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OSError(f"the folder of {what} does not exist: {folder}")
    if os.path.isdir(path):
        raise OSError(f"{what} is a folder: {path}")
    probe = temp_path(path)
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise OSError(f"cannot write {what} in {folder}: {exc.strerror}") from None
    os.close(fd)
    os.unlink(probe)


def _sync_folder(folder):
    # The rename lives in the folder; flushing it makes it durable. POSIX only (Windows cannot
    # open a folder this way) and best effort: some file systems refuse.
    if os.name != "posix":
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
