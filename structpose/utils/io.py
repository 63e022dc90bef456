"""Writing output files safely: all or nothing, never a half-written file."""

import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write"]


def atomic_write(path, write_fn):
    """Write ``path`` through a temporary file in the same folder, then rename it.

    A crash or an error in ``write_fn`` leaves ``path`` as it was (absent or
    the old content) and no temporary file behind; readers never see a
    partial file, because the final step is one ``os.replace`` on the same
    file system.

    Parameters
    ----------
    path : str or path-like
        The file to write; its folder must exist.
    write_fn : callable ``write_fn(tmp_path)``
        Writes the whole content to ``tmp_path`` (a str). The temporary name
        keeps the suffix of ``path``, so writers that pick a format from the
        extension (``savefig``, ``joblib.dump``) behave as they would on
        ``path``.

    Returns
    -------
    path : pathlib.Path
    """
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise FileNotFoundError(f"output folder not found: {folder} (for {path})")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write_fn(tmp)
        # mkstemp creates the file 0600; give it the mode a plain open() would.
        os.chmod(tmp, _default_mode(path))
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _default_mode(path):
    """The mode of the file being replaced, else 0o666 minus the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask
