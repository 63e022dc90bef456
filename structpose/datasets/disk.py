"""A dataset on disk: depth as uint16 millimetres in ``.npy`` files, read by sample.

Layout of a dataset folder::

    folder/
        depth.npy     uint16 (n_samples, height, width), millimetres, 0 = no reading
        joints.npy    float64 (n_samples, n_joints, 3), (u, v, depth): pixels and metres

Both are plain NumPy files (``np.load(folder / "depth.npy", mmap_mode="r")``
opens the images without reading them). Millimetres are the sensors' own
unit and the renderer's quantisation, so the round trip through uint16 is
exact to 1 mm, at half the size of float32 metres: 60,000 images of
212 x 256 take 6.5 GB.

:class:`NpyDataset` reads images with positioned reads (``os.pread``) rather
than through a memory map, so the pages it touches stay in the operating
system's file cache and are not counted in the process's resident memory.
"""

import os
from pathlib import Path

import numpy as np

from ..utils.io import atomic_write
from ..utils.progress import progress
from ..utils.validation import check_joints_against_images, check_positive
from ..skeleton import K2HGD
from .base import DepthDataset, as_dataset

__all__ = ["NpyDataset", "save_dataset", "render_dataset"]

_MM = np.float32(0.001)


class NpyDataset(DepthDataset):
    """The dataset stored in ``folder`` (see the module docstring).

    Parameters
    ----------
    folder : str or path-like
        Holds ``depth.npy`` and ``joints.npy``.

    Raises
    ------
    FileNotFoundError
        If a file is missing.
    ValueError
        Naming the file: not a ``.npy`` file, not of the documented dtypes and
        shapes, ``depth.npy`` shorter than its header announces, or joints
        that are not finite metric ``(u, v, depth)`` (all of them are read
        and checked: they are small).
    """

    def __init__(self, folder):
        self.folder = Path(folder).expanduser()
        depth_path, joints_path = self.folder / "depth.npy", self.folder / "joints.npy"
        for path in (depth_path, joints_path):
            if not path.is_file():
                raise FileNotFoundError(f"dataset file not found: {path} (a dataset folder "
                                        "holds depth.npy and joints.npy; see save_dataset)")
        shape, dtype, fortran_order, self._offset = _npy_header(depth_path)
        if dtype != np.uint16 or len(shape) != 3 or fortran_order:
            raise ValueError(f"{depth_path}: expected a C-ordered uint16 array of shape "
                             f"(n_samples, height, width) in millimetres, got {dtype} "
                             f"of shape {shape}")
        expected = self._offset + 2 * int(np.prod(shape))
        size = depth_path.stat().st_size
        if size < expected:
            raise ValueError(f"{depth_path}: truncated: its header announces {shape[0]} images "
                             f"of {shape[1]}x{shape[2]} ({expected} bytes), the file has "
                             f"{size} bytes")
        self.joints = _read_joints(joints_path, shape[0])
        self.image_shape = shape[1:]
        self.n_joints = self.joints.shape[1]
        self._depth_path = depth_path
        # Pickled with the dataset, so that a cache keyed on it
        # (StructPose(memory=)) sees a rewritten file.
        self._stamp = _stamp(depth_path)

    def __len__(self):
        return len(self.joints)

    def _read(self, indices):
        height, width = self.image_shape
        size = height * width * 2
        X = np.empty((len(indices), height, width), np.float32)
        buffer = np.empty((height, width), np.uint16)
        with open(self._depth_path, "rb", buffering=0) as f:
            for row, index in enumerate(indices):
                got = os.preadv(f.fileno(), [memoryview(buffer).cast("B")],
                                self._offset + int(index) * size)
                if got != size:
                    raise ValueError(f"{self._depth_path}: truncated at image {index}")
                np.multiply(buffer, _MM, out=X[row])
        return X, self.joints[indices]



def _npy_header(path):
    """``(shape, dtype, fortran_order, data offset)`` of a ``.npy`` file, read from its header."""
    readers = {(1, 0): np.lib.format.read_array_header_1_0,
               (2, 0): np.lib.format.read_array_header_2_0}
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version not in readers:
                raise ValueError(f"unsupported .npy format version {version}")
            shape, fortran_order, dtype = readers[version](f)
            return shape, dtype, fortran_order, f.tell()
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"{path}: not a readable .npy file ({exc})") from None


def _read_joints(path, n_samples):
    """The joints of ``joints.npy``, float64 ``(n_samples, n_joints, 3)``, finite and metric."""
    try:
        joints = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"{path}: not a readable .npy array of joints ({exc})") from None
    if not (np.issubdtype(joints.dtype, np.integer) or np.issubdtype(joints.dtype, np.floating)):
        raise ValueError(f"{path}: expected joints as numbers, got dtype {joints.dtype}")
    if joints.ndim != 3 or joints.shape[0] != n_samples or joints.shape[2] != 3:
        raise ValueError(f"{path}: expected joints of shape ({n_samples}, n_joints, 3), got "
                         f"{joints.shape}")
    joints = joints.astype(np.float64, copy=False)
    bad = np.flatnonzero(~np.isfinite(joints).all(axis=(1, 2)))
    if bad.size:
        raise ValueError(f"{path}: the joints of sample(s) {bad[:10].tolist()}"
                         f"{' ...' if bad.size > 10 else ''} hold NaN or infinity; every joint "
                         "needs finite (u, v, depth): pixels and metres")
    return check_joints_against_images(joints, None, str(path))


def _stamp(path):
    stat = path.stat()
    return stat.st_size, stat.st_mtime_ns


def _to_millimetres(X):
    """float metres -> uint16 millimetres (0 stays 0; beyond 65.5 m is refused)."""
    mm = np.rint(np.asarray(X, dtype=np.float64) * 1000)
    if (mm > np.iinfo(np.uint16).max).any():
        raise ValueError("X holds depth beyond 65.535 m, which uint16 millimetres cannot store")
    return mm.astype(np.uint16)


def _write_npy(path, shape, chunks):
    """A uint16 ``.npy`` file of ``shape`` from consecutive chunks along axis 0.

    Written with plain file writes, not through a memory map, so that the
    pages written are not counted in the writer's resident memory.
    """
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(np.uint16)),
              "fortran_order": False, "shape": tuple(shape)}
    written = 0
    with open(path, "wb") as f:
        np.lib.format.write_array_header_2_0(f, header)
        for chunk in chunks:
            f.write(np.ascontiguousarray(chunk, dtype=np.uint16).tobytes())
            written += len(chunk)
    if written != shape[0]:
        raise ValueError(f"{path}: wrote {written} images of the {shape[0]} announced")


def _open_folder(folder, overwrite):
    folder = Path(folder).expanduser()
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"{folder} is a file, expected a dataset folder")
    existing = [p for p in (folder / "depth.npy", folder / "joints.npy") if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{existing[0]} exists; pass overwrite=True to replace it")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def save_dataset(folder, X, y, *, overwrite=False):
    """Write depth images and joints as an :class:`NpyDataset` folder.

    Parameters
    ----------
    folder : str or path-like
    X : array-like of shape (n_samples, height, width)
        Depth, metres (stored as rounded millimetres).
    y : array-like of shape (n_samples, n_joints, 3)
        ``(u, v, depth)``: pixels and metres.
    overwrite : bool, default=False

    Returns
    -------
    dataset : NpyDataset
    """
    data = as_dataset(X, y)
    folder = _open_folder(folder, overwrite)

    chunks = (_to_millimetres(X_chunk) for _, X_chunk, _ in data.chunks(1000))
    atomic_write(folder / "depth.npy", lambda tmp: _write_npy(tmp, data.shape, chunks))
    atomic_write(folder / "joints.npy", lambda tmp: np.save(tmp, data.y))
    return NpyDataset(folder)


def render_dataset(folder, n_samples, *, image_shape=(212, 256), camera=None,
                   difficulty="normal", bodies="training", body_model="capsules",
                   sensor="kinect_v2", distance=None, chunk_size=1000, overwrite=False,
                   n_jobs=None, random_state=None, verbose=0):
    """Render synthetic images straight to an :class:`NpyDataset` folder.

    The images are those of ``make_depth_poses(n_samples, ...)`` with the same
    arguments (sample ``i`` is the same whatever ``n_samples`` and
    ``chunk_size``), rendered and written ``chunk_size`` at a time, so memory
    stays bounded by one chunk whatever ``n_samples``. The
    files appear under their final names only when every chunk is written.

    Parameters
    ----------
    folder : str or path-like
    n_samples : int
    image_shape, camera, difficulty, bodies, body_model, sensor, distance, n_jobs, random_state
        As in :func:`~structpose.datasets.make_depth_poses`.
    chunk_size : int, default=1000
        Images rendered per chunk (0.2 GB of float32 at 212 x 256).
    overwrite : bool, default=False
    verbose : int, default=0
        Progress bar (with ETA) over chunks.

    Returns
    -------
    dataset : NpyDataset
    """
    from .synthetic import (check_bodies, check_body_model, check_camera, check_difficulty,
                            check_sensor, render_samples, sample_seeds)

    check_positive(n_samples, "n_samples", integer=True)
    check_positive(chunk_size, "chunk_size", integer=True)
    camera = check_camera(camera, image_shape)
    level = check_difficulty(difficulty)
    held_out = check_bodies(bodies)
    smooth = check_body_model(body_model)
    sensor, distance = check_sensor(sensor, distance)
    folder = _open_folder(folder, overwrite)
    seeds = sample_seeds(n_samples, random_state)
    joints = np.empty((n_samples, K2HGD.n_joints, 3))

    def chunks():
        # closed on an error or interruption too, so that its line is cleared
        with progress(total=n_samples, verbose=verbose, desc="render_dataset") as bar:
            for start in range(0, n_samples, chunk_size):
                stop = min(start + chunk_size, n_samples)
                X, joints[start:stop] = render_samples(seeds[start:stop], camera, level,
                                                       held_out=held_out, smooth=smooth,
                                                       sensor=sensor, distance=distance,
                                                       n_jobs=n_jobs)
                yield _to_millimetres(X)
                bar.update(stop - start)

    atomic_write(folder / "depth.npy",
                 lambda tmp: _write_npy(tmp, (n_samples, camera.height, camera.width), chunks()))
    atomic_write(folder / "joints.npy", lambda tmp: np.save(tmp, joints))
    return NpyDataset(folder)
