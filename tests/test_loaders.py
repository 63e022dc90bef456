"""Loaders on tiny datasets written in exactly the released K2HPD and ITOP layouts."""

import gzip
import shutil
import sys

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
Image = pytest.importorskip("PIL.Image")

from structpose.datasets import loaders  # noqa: E402
from structpose.datasets.loaders import K2HPD_FILE_ORDER, load_itop, load_k2hpd  # noqa: E402
from structpose.skeleton import ITOP, K2HGD  # noqa: E402
from structpose.utils.validation import check_depth_images, check_joints  # noqa: E402

H, W = 212, 256  # K2HPD image size (rows, columns)


# -- K2HPD fixtures ---------------------------------------------------------------
def k2hpd_image(seed):
    """A 3-channel 8-bit image whose channel 0 is non-zero everywhere."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    image[..., 0] = rng.integers(1, 256, size=(H, W))
    return image


def k2hpd_coords(seed):
    """File-order (19, 2) integer pixel coordinates inside the image."""
    rng = np.random.default_rng(100 + seed)
    return np.stack([rng.integers(10, W - 10, 19), rng.integers(10, H - 10, 19)], axis=1)


def anno_line(name, coords):
    return name + " " + ",".join(str(int(c)) for c in np.asarray(coords).ravel())


def write_k2hpd(root, images, lines, split="train", annos_dir=None):
    """Write ``images`` (name -> (H, W, 3) uint8) and raw annotation ``lines``."""
    image_dir = root / "depth_data" / "depth_images"
    image_dir.mkdir(parents=True, exist_ok=True)
    for name, image in images.items():
        Image.fromarray(image).save(image_dir / name)
    annos_dir = root if annos_dir is None else annos_dir
    # The released files use "\n"; the NUL-prefixed lines come in through ``lines``.
    (annos_dir / f"{split}_annos.txt").write_bytes(("\n".join(lines) + "\n\n\n").encode())
    return root


@pytest.fixture
def k2hpd(tmp_path):
    names = ["00000001.png", "00000002.png", "00000003.png"]
    images = {n: k2hpd_image(i) for i, n in enumerate(names)}
    coords = [k2hpd_coords(i) for i in range(3)]
    lines = [anno_line(n, c) for n, c in zip(names, coords)]
    lines[1] = "\x00\x00\x00" + lines[1]  # as in the released train_annos.txt
    write_k2hpd(tmp_path, images, lines)
    return tmp_path, names, [images[n] for n in names], coords


def test_k2hpd_reads_channel0_and_maps_file_columns_to_k2hgd(k2hpd):
    root, names, images, coords = k2hpd
    X, y, info = load_k2hpd(root, return_info=True, verbose=1)
    assert X.dtype == np.float32 and X.shape == (3, H, W)
    check_joints(y, K2HGD.n_joints)
    # Levels are not metres: estimators refuse them and say how to convert them.
    with pytest.raises(ValueError, match="X looks like 8-bit depth levels.*depth_scale"):
        check_depth_images(X)
    assert y.dtype == np.float64 and y.shape == (3, 19, 3)
    np.testing.assert_array_equal(X, np.stack([im[..., 0] for im in images]))
    assert info["names"] == names
    for n in range(3):
        for column, joint in enumerate(K2HPD_FILE_ORDER):
            k = K2HGD.index(joint)
            np.testing.assert_array_equal(y[n, k, :2], coords[n][column])
            # Every pixel is valid, so the level is the image value at the joint.
            assert y[n, k, 2] == images[n][coords[n][column][1], coords[n][column][0], 0]
    assert not info["depth_filled"].any()


def test_k2hpd_default_order_puts_file_spine_at_middle_spine(k2hpd):
    root, _, _, coords = k2hpd
    _, y = load_k2hpd(root)
    np.testing.assert_array_equal(y[0, K2HGD.index("MiddleSpine"), :2], coords[0][2])
    np.testing.assert_array_equal(y[0, K2HGD.index("RightHand"), :2], coords[0][5])
    np.testing.assert_array_equal(y[0, K2HGD.index("LeftWrist"), :2], coords[0][18])


def test_k2hpd_k2hgd_joint_order_is_identity(k2hpd):
    root, _, _, coords = k2hpd
    _, y = load_k2hpd(root, joint_order=K2HGD.names)
    np.testing.assert_array_equal(y[..., :2], np.stack(coords))


def nearest_valid_value(image, u, v):
    """Brute force: clip to the image, then the value of the closest non-zero pixel."""
    col, row = np.clip(round(u), 0, image.shape[1] - 1), np.clip(round(v), 0, image.shape[0] - 1)
    rows, cols = np.nonzero(image)
    nearest = np.argmin((rows - row) ** 2 + (cols - col) ** 2)
    return image[rows[nearest], cols[nearest]]


def test_k2hpd_level_at_hole_or_outside_comes_from_nearest_valid_pixel(tmp_path):
    image = k2hpd_image(7)
    coords = k2hpd_coords(7)
    coords[3:] = np.clip(coords[3:], 100, 200)   # the other joints stay clear of the holes
    coords[0] = (50, 60)
    # A hole around joint 0 whose closest valid pixel is unique: (row 58, col 50).
    image[59:66, 46:55, 0] = 0
    coords[1] = (W + 40, 100)        # right of the image: clipped to column W - 1
    coords[2] = (-3, -8)             # above-left: clipped to the corner
    image[0:3, 0:2, 0] = 0           # ... which is a hole too
    write_k2hpd(tmp_path, {"00000001.png": image}, [anno_line("00000001.png", coords)])
    _, y, info = load_k2hpd(tmp_path, joint_order=K2HGD.names, return_info=True)
    level = image[..., 0]
    assert y[0, 0, 2] == level[58, 50]
    assert y[0, 1, 2] == level[100, W - 1]
    assert y[0, 2, 2] == nearest_valid_value(level, -3, -8)
    np.testing.assert_array_equal(y[0, 1, :2], (W + 40, 100))   # labels kept as annotated
    expected_filled = np.zeros(19, bool)
    expected_filled[:3] = True
    np.testing.assert_array_equal(info["depth_filled"][0], expected_filled)
    for k in range(3, 19):
        assert y[0, k, 2] == level[coords[k][1], coords[k][0]]


def test_k2hpd_all_zero_image_gives_level_zero_not_nan(tmp_path):
    image = np.zeros((H, W, 3), np.uint8)
    write_k2hpd(tmp_path, {"00000001.png": image}, [anno_line("00000001.png", k2hpd_coords(0))])
    X, y, info = load_k2hpd(tmp_path, return_info=True)
    assert not X.any()
    np.testing.assert_array_equal(y[0, :, 2], 0.0)
    assert info["depth_filled"].all()


def test_k2hpd_indices_and_max_samples_select_annotation_lines(k2hpd):
    root, names, images, coords = k2hpd
    X, y, info = load_k2hpd(root, indices=[2, 0, 2], joint_order=K2HGD.names,
                            return_info=True)
    assert info["names"] == [names[2], names[0], names[2]]
    np.testing.assert_array_equal(X[1], images[0][..., 0])
    np.testing.assert_array_equal(y[0, :, :2], coords[2])
    X, _ = load_k2hpd(root, max_samples=2)
    np.testing.assert_array_equal(X, np.stack([images[0][..., 0], images[1][..., 0]]))
    assert load_k2hpd(root, max_samples=10)[0].shape[0] == 3


def test_k2hpd_test_split_annotations_inside_depth_data_and_names_without_suffix(tmp_path):
    images = {"00000009.png": k2hpd_image(9)}
    (tmp_path / "depth_data").mkdir()
    write_k2hpd(tmp_path, images, ["\x00" + anno_line("00000009", k2hpd_coords(9)), ""],
                split="test", annos_dir=tmp_path / "depth_data")
    X, _, info = load_k2hpd(tmp_path, split="test", return_info=True)
    np.testing.assert_array_equal(X[0], images["00000009.png"][..., 0])
    assert info["names"] == ["00000009"]


def test_k2hpd_crlf_line_endings(tmp_path):
    images = {"00000001.png": k2hpd_image(1), "00000002.png": k2hpd_image(2)}
    coords = [k2hpd_coords(1), k2hpd_coords(2)]
    write_k2hpd(tmp_path, images, [])
    text = "\r\n".join(anno_line(n, c) for n, c in zip(images, coords))
    (tmp_path / "train_annos.txt").write_bytes(b"\x00" + text.encode() + b"\r\n\r\n")
    _, y, info = load_k2hpd(tmp_path, joint_order=K2HGD.names, return_info=True)
    assert info["names"] == list(images)
    np.testing.assert_array_equal(y[..., :2], np.stack(coords))


def test_k2hpd_grey_png_is_accepted(tmp_path):
    image = k2hpd_image(3)[..., 0]
    write_k2hpd(tmp_path, {"00000001.png": image}, [anno_line("00000001.png", k2hpd_coords(3))])
    np.testing.assert_array_equal(load_k2hpd(tmp_path)[0][0], image)


def test_k2hpd_depth_scale_gives_metres_the_estimators_accept(k2hpd):
    root, _, images, _ = k2hpd
    levels, y_levels = load_k2hpd(root)
    X, y = load_k2hpd(root, depth_scale=4.5 / 255)
    check_depth_images(X), check_joints(y, K2HGD.n_joints)   # what estimators accept
    np.testing.assert_allclose(X, levels * np.float32(4.5 / 255))
    np.testing.assert_allclose(y[..., 2], y_levels[..., 2] * 4.5 / 255)
    np.testing.assert_array_equal(y[..., :2], y_levels[..., :2])   # pixels are not scaled


def test_k2hpd_depth_scale_that_is_not_metric_is_refused(k2hpd):
    with pytest.raises(ValueError, match=r"depth_scale=1\b.*looks like 8-bit depth levels"):
        load_k2hpd(k2hpd[0], depth_scale=1)
    with pytest.raises(ValueError, match="depth_scale must be > 0"):
        load_k2hpd(k2hpd[0], depth_scale=0)


# -- K2HPD errors ---------------------------------------------------------------
def test_k2hpd_missing_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_k2hpd(tmp_path / "nowhere")


def test_k2hpd_root_that_is_a_file_says_so(k2hpd):
    with pytest.raises(NotADirectoryError, match="is a file, not a folder"):
        load_k2hpd(k2hpd[0] / "train_annos.txt")


def test_k2hpd_missing_annotation_file(k2hpd):
    root = k2hpd[0]
    with pytest.raises(FileNotFoundError, match="test_annos.txt"):
        load_k2hpd(root, split="test")


def test_k2hpd_missing_image_folder(tmp_path):
    (tmp_path / "train_annos.txt").write_text(anno_line("00000001.png", k2hpd_coords(0)))
    with pytest.raises(FileNotFoundError, match="depth_images"):
        load_k2hpd(tmp_path)


def test_k2hpd_missing_image_names_file_and_line(k2hpd):
    root = k2hpd[0]
    (root / "depth_data" / "depth_images" / "00000002.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"00000002\.png.*line 2 of .*train_annos\.txt"):
        load_k2hpd(root)


def rewrite_line(root, number, text):
    path = root / "train_annos.txt"
    lines = path.read_text().split("\n")
    lines[number - 1] = text
    path.write_text("\n".join(lines))


@pytest.mark.parametrize("bad_line, message", [
    ("00000002.png " + ",".join(["1"] * 37), "expected 38 comma-separated coordinates"),
    ("\x00\x0000000002.png " + ",".join(["1"] * 40), "got 40"),
    ("00000002.png " + ",".join(["1"] * 36 + ["x7", "2"]), "cannot parse coordinate 'x7'"),
    ("00000002.png " + ",".join(["1"] * 37 + ["nan"]), "must be finite"),
    ("00000002.png", "expected '<imgname> x1,y1"),
])
def test_k2hpd_malformed_line_names_file_and_line(k2hpd, bad_line, message):
    root = k2hpd[0]
    rewrite_line(root, 2, bad_line)
    with pytest.raises(ValueError, match=rf"train_annos\.txt, line 2: .*{message}"):
        load_k2hpd(root)


def test_k2hpd_trailing_comma_is_tolerated(k2hpd):
    root, _, _, coords = k2hpd
    rewrite_line(root, 1, anno_line("00000001.png", coords[0]) + ",")
    _, y = load_k2hpd(root, joint_order=K2HGD.names)
    np.testing.assert_array_equal(y[0, :, :2], coords[0])


def test_k2hpd_truncated_png(k2hpd):
    path = k2hpd[0] / "depth_data" / "depth_images" / "00000003.png"
    path.write_bytes(path.read_bytes()[:400])
    with pytest.raises(ValueError, match=r"00000003\.png: cannot read PNG"):
        load_k2hpd(k2hpd[0])


def test_k2hpd_16_bit_png_is_rejected(k2hpd):
    path = k2hpd[0] / "depth_data" / "depth_images" / "00000001.png"
    Image.fromarray(np.full((H, W), 1000, np.uint16)).save(path)
    with pytest.raises(ValueError, match=r"00000001\.png: expected an 8-bit"):
        load_k2hpd(k2hpd[0])


def test_k2hpd_image_of_other_size(k2hpd):
    path = k2hpd[0] / "depth_data" / "depth_images" / "00000002.png"
    Image.fromarray(np.ones((H, W + 1, 3), np.uint8)).save(path)
    with pytest.raises(ValueError, match=r"00000002\.png: image of shape \(212, 257\)"):
        load_k2hpd(k2hpd[0])


def test_k2hpd_bad_split(k2hpd):
    with pytest.raises(ValueError, match="split must be 'train' or 'test'"):
        load_k2hpd(k2hpd[0], split="val")


@pytest.mark.parametrize("order, message", [
    (K2HGD.names[:18], "got 18 names, missing .'LeftFoot'."),
    (K2HGD.names[:18] + ("Pelvis",), "unknown .'Pelvis'."),
    (K2HGD.names[:18] + ("Head",), "with repeats"),
])
def test_k2hpd_bad_joint_order(k2hpd, order, message):
    with pytest.raises(ValueError, match=f"joint_order must be a permutation.*{message}"):
        load_k2hpd(k2hpd[0], joint_order=order)


def test_k2hpd_joint_order_string_is_rejected(k2hpd):
    with pytest.raises(TypeError, match="joint_order"):
        load_k2hpd(k2hpd[0], joint_order="Head")


def test_k2hpd_indices_and_max_samples_are_exclusive(k2hpd):
    with pytest.raises(ValueError, match="not both"):
        load_k2hpd(k2hpd[0], indices=[0], max_samples=1)


@pytest.mark.parametrize("indices", [[3], [-1], [], [[0]], [0.5]])
def test_k2hpd_bad_indices(k2hpd, indices):
    with pytest.raises(ValueError, match="indices must"):
        load_k2hpd(k2hpd[0], indices=indices)


@pytest.mark.parametrize("max_samples, error", [(0, ValueError), (1.5, TypeError)])
def test_k2hpd_bad_max_samples(k2hpd, max_samples, error):
    with pytest.raises(error, match="max_samples"):
        load_k2hpd(k2hpd[0], max_samples=max_samples)


def test_k2hpd_empty_annotation_file(k2hpd):
    (k2hpd[0] / "train_annos.txt").write_bytes(b"\x00\x00\n\n")
    with pytest.raises(ValueError, match=r"train_annos\.txt: no samples"):
        load_k2hpd(k2hpd[0])


def test_k2hpd_without_pillow_names_the_io_extra(k2hpd, monkeypatch):
    monkeypatch.setitem(sys.modules, "PIL.Image", None)
    with pytest.raises(ImportError, match=r"Pillow.*structpose\[io\]"):
        load_k2hpd(k2hpd[0])


# -- ITOP fixtures --------------------------------------------------------------
C_ITOP = 3.50666662e-3  # ITOP projection constant, 1 / focal length in pixels


def itop_arrays(n_frames=4, seed=0):
    """Arrays with the released dtypes and shapes; frame 1 is invalid."""
    rng = np.random.default_rng(seed)
    world = np.stack([rng.uniform(-0.8, 0.8, (n_frames, 15)),
                      rng.uniform(-0.9, 0.9, (n_frames, 15)),
                      rng.uniform(2.0, 4.0, (n_frames, 15))], axis=2).astype(np.float32)
    u = 160 + world[..., 0] / (C_ITOP * world[..., 2])
    v = 120 - world[..., 1] / (C_ITOP * world[..., 2])
    depth = rng.uniform(1.0, 5.0, (n_frames, 240, 320)).astype(np.float16)
    depth[:, :40] = 0  # no reading
    is_valid = np.ones(n_frames, np.uint8)
    is_valid[1] = 0
    return {
        "ids": np.array([f"{p:02d}_{f:05d}".encode() for p, f in
                         zip(rng.integers(0, 20, n_frames), range(n_frames))]),
        "depth": depth,
        "is_valid": is_valid,
        "visible_joints": rng.integers(0, 2, (n_frames, 15)).astype(np.uint8),
        "image_coordinates": np.rint(np.stack([u, v], axis=2)).astype(np.int64),
        "real_world_coordinates": world,
        "segmentation": np.full((n_frames, 240, 320), -1, np.int8),
    }


def write_itop(prefix, arrays, *, gz=False, drop=()):
    """Write ``<prefix>_depth_map.h5`` and ``<prefix>_labels.h5`` (``.h5.gz`` with gz)."""
    files = {
        "depth_map": {"id": arrays["ids"], "data": arrays["depth"]},
        "labels": {"id": arrays["ids"], **{k: arrays[k] for k in (
            "is_valid", "visible_joints", "image_coordinates", "real_world_coordinates",
            "segmentation")}},
    }
    paths = []
    for kind, datasets in files.items():
        path = prefix.with_name(f"{prefix.name}_{kind}.h5")
        with h5py.File(path, "w") as f:
            for key, value in datasets.items():
                if key not in drop:
                    f[key] = value
        if gz:
            with open(path, "rb") as src, gzip.open(f"{path}.gz", "wb") as dst:
                shutil.copyfileobj(src, dst)
            path.unlink()
            path = path.with_name(path.name + ".gz")
        paths.append(path)
    return tuple(paths)


@pytest.fixture
def itop(tmp_path):
    arrays = itop_arrays()
    prefix = tmp_path / "ITOP_side_train"
    return prefix, arrays, write_itop(prefix, arrays)


def test_itop_prefix_drops_invalid_frames_and_casts_float16(itop):
    prefix, a, _ = itop
    X, y = load_itop(prefix, verbose=1)
    check_depth_images(X), check_joints(y, ITOP.n_joints)
    valid = [0, 2, 3]
    assert X.dtype == np.float32 and X.shape == (3, 240, 320)
    np.testing.assert_array_equal(X, a["depth"][valid].astype(np.float32))
    assert y.dtype == np.float64 and y.shape == (3, ITOP.n_joints, 3)
    np.testing.assert_array_equal(y[..., :2], a["image_coordinates"][valid])
    np.testing.assert_array_equal(y[..., 2], a["real_world_coordinates"][valid, :, 2])


def millimetre_itop(tmp_path):
    a = itop_arrays()
    a["depth"] = (a["depth"].astype(np.float32) * 1000).astype(np.float32)
    a["real_world_coordinates"] = a["real_world_coordinates"] * 1000
    prefix = tmp_path / "ITOP_side_train"
    write_itop(prefix, a)
    return prefix, a


def test_itop_millimetre_files_are_refused_and_depth_scale_converts_them(tmp_path):
    prefix, a = millimetre_itop(tmp_path)
    with pytest.raises(ValueError, match=r"ITOP depth .* looks like millimetres \(median valid "
                                         r"depth \d+\).*depth_scale=0\.001"):
        load_itop(prefix)
    X, y, info = load_itop(prefix, depth_scale=0.001, return_info=True)
    check_depth_images(X), check_joints(y, ITOP.n_joints)
    valid = [0, 2, 3]
    np.testing.assert_allclose(X, a["depth"][valid] * np.float32(0.001))
    np.testing.assert_allclose(y[..., 2], a["real_world_coordinates"][valid, :, 2] * 0.001,
                               rtol=1e-6)
    np.testing.assert_array_equal(y[..., :2], a["image_coordinates"][valid])
    np.testing.assert_allclose(info["world_joints"], a["real_world_coordinates"][valid] * 0.001,
                               rtol=1e-6)


def test_itop_millimetre_labels_with_metric_depth_are_refused(tmp_path):
    a = itop_arrays()
    a["real_world_coordinates"] = a["real_world_coordinates"] * 1000
    prefix = tmp_path / "ITOP_side_train"
    write_itop(prefix, a)
    with pytest.raises(ValueError, match="ITOP labels .*: labels look like millimetres"):
        load_itop(prefix, coordinates="world")


def test_itop_bad_depth_scale(itop):
    with pytest.raises(ValueError, match="depth_scale must be > 0"):
        load_itop(itop[0], depth_scale=-1.0)
    with pytest.raises(TypeError, match="depth_scale must be a real number"):
        load_itop(itop[0], depth_scale="0.001")


def test_itop_all_frames_with_info(itop):
    prefix, a, _ = itop
    X, y, info = load_itop(str(prefix), valid_only=False, return_info=True)
    assert X.shape[0] == 4
    np.testing.assert_array_equal(info["is_valid"], [True, False, True, True])
    assert info["ids"] == [i.decode() for i in a["ids"]]
    np.testing.assert_array_equal(info["visible_joints"], a["visible_joints"] == 1)
    assert info["visible_joints"].dtype == bool
    np.testing.assert_array_equal(info["world_joints"], a["real_world_coordinates"])
    np.testing.assert_array_equal(y[..., :2], a["image_coordinates"])


def test_itop_world_coordinates(itop):
    prefix, a, _ = itop
    _, y = load_itop(prefix, coordinates="world")
    np.testing.assert_array_equal(y, a["real_world_coordinates"][[0, 2, 3]])


def test_itop_gzipped_files_match_uncompressed(itop, tmp_path):
    prefix, a, _ = itop
    gz_prefix = tmp_path / "gz" / "ITOP_side_test"
    gz_prefix.parent.mkdir()
    write_itop(gz_prefix, a, gz=True)
    assert sorted(p.name for p in gz_prefix.parent.iterdir()) == [
        "ITOP_side_test_depth_map.h5.gz", "ITOP_side_test_labels.h5.gz"]
    for expected, got in zip(load_itop(prefix), load_itop(gz_prefix)):
        np.testing.assert_array_equal(got, expected)


def test_itop_explicit_pair_of_paths(itop, tmp_path):
    prefix, a, (depth_path, labels_path) = itop
    gz_labels = write_itop(tmp_path / "other", a, gz=True)[1]
    X, y = load_itop((depth_path, gz_labels))
    np.testing.assert_array_equal(X, a["depth"][[0, 2, 3]].astype(np.float32))
    np.testing.assert_array_equal(y, load_itop(prefix)[1])


def test_itop_indices_across_read_blocks(itop, monkeypatch):
    prefix, a, _ = itop
    monkeypatch.setattr(loaders, "_ITOP_BLOCK", 2)
    X, y, info = load_itop(prefix, valid_only=False, indices=[3, 0, 2, 0], return_info=True)
    np.testing.assert_array_equal(X, a["depth"][[3, 0, 2, 0]].astype(np.float32))
    np.testing.assert_array_equal(y[..., :2], a["image_coordinates"][[3, 0, 2, 0]])
    # Positions count among the returned (valid) frames: 1 -> file frame 2.
    X, _, info = load_itop(prefix, indices=[1], return_info=True)
    assert info["ids"] == [a["ids"][2].decode()]
    X, _ = load_itop(prefix, max_samples=2)
    np.testing.assert_array_equal(X, a["depth"][[0, 2]].astype(np.float32))


def test_itop_non_finite_depth_is_no_reading_and_invalid_labels_are_zeroed(tmp_path):
    a = itop_arrays()
    a["depth"][0, 100, 100] = np.nan
    a["depth"][2, 5, 7] = np.inf
    a["real_world_coordinates"][1] = np.nan      # frame 1 is invalid
    write_itop(tmp_path / "ITOP_top_test", a)
    X, y, info = load_itop(tmp_path / "ITOP_top_test", valid_only=False, return_info=True)
    assert X[0, 100, 100] == 0 and X[2, 5, 7] == 0 and np.isfinite(X).all()
    np.testing.assert_array_equal(y[1, :, 2], 0.0)
    np.testing.assert_array_equal(info["world_joints"][1], 0.0)


# -- ITOP errors ----------------------------------------------------------------
def test_itop_nan_label_in_valid_frame(tmp_path):
    a = itop_arrays()
    a["real_world_coordinates"][2, 4, 1] = np.nan
    write_itop(tmp_path / "ITOP_side_train", a)
    with pytest.raises(ValueError, match=r"labels\.h5: real_world_coordinates of valid frame 2"):
        load_itop(tmp_path / "ITOP_side_train")


@pytest.mark.parametrize("kind", ["depth_map", "labels"])
def test_itop_missing_file_from_prefix(itop, kind):
    prefix = itop[0]
    prefix.with_name(f"{prefix.name}_{kind}.h5").unlink()
    with pytest.raises(FileNotFoundError, match=f"ITOP_side_train_{kind}.h5.gz"):
        load_itop(prefix)


def test_itop_missing_file_in_pair(itop, tmp_path):
    depth_path = itop[2][0]
    with pytest.raises(FileNotFoundError, match="missing_labels.h5"):
        load_itop((depth_path, tmp_path / "missing_labels.h5"))


def test_itop_single_file_is_not_a_prefix(itop):
    with pytest.raises(ValueError, match="is a single file"):
        load_itop(itop[2][0])


def test_itop_bad_path_type():
    with pytest.raises(TypeError, match="path_or_prefix"):
        load_itop(42)


@pytest.mark.parametrize("key, file", [("data", "depth_map"), ("id", "depth_map"),
                                       ("is_valid", "labels"),
                                       ("real_world_coordinates", "labels")])
def test_itop_missing_dataset_names_file_and_key(tmp_path, key, file):
    a = itop_arrays()
    depth_map, labels = write_itop(tmp_path / "ITOP_side_train", a)
    # Drop the key from one file only.
    path = {"depth_map": depth_map, "labels": labels}[file]
    with h5py.File(path, "a") as f:
        del f[key]
    with pytest.raises(ValueError, match=rf"{file}\.h5: missing HDF5 dataset\(s\) \['{key}'\]"):
        load_itop(tmp_path / "ITOP_side_train")


def test_itop_ids_differ(tmp_path):
    a = itop_arrays()
    depth_map, _ = write_itop(tmp_path / "ITOP_side_train", a)
    with h5py.File(depth_map, "a") as f:
        f["id"][2] = b"99_99999"
    with pytest.raises(ValueError, match=r"frame ids differ .* first at 2: '99_99999' vs '"):
        load_itop(tmp_path / "ITOP_side_train")


def test_itop_frame_counts_differ(tmp_path):
    a = itop_arrays()
    depth_map, _ = write_itop(tmp_path / "ITOP_side_train", a)
    b = itop_arrays(n_frames=3)
    with h5py.File(depth_map, "w") as f:
        f["id"], f["data"] = b["ids"], b["depth"]
    with pytest.raises(ValueError, match=r"depth_map\.h5 has 3 frames but .*labels\.h5 has 4"):
        load_itop(tmp_path / "ITOP_side_train")


def test_itop_depth_data_count_differs_from_its_ids(tmp_path):
    a = itop_arrays()
    depth_map, _ = write_itop(tmp_path / "ITOP_side_train", a)
    with h5py.File(depth_map, "a") as f:
        del f["data"]
        f["data"] = a["depth"][:3]
    with pytest.raises(ValueError, match=r"depth_map\.h5: dataset 'data' must have shape"):
        load_itop(tmp_path / "ITOP_side_train")


def test_itop_wrong_label_shape(tmp_path):
    a = itop_arrays()
    a["image_coordinates"] = a["image_coordinates"][:, :14]
    write_itop(tmp_path / "ITOP_side_train", a)
    with pytest.raises(ValueError, match=r"labels\.h5: dataset 'image_coordinates' must have "
                                         r"shape \(4, 15, 2\).*got \(4, 14, 2\)"):
        load_itop(tmp_path / "ITOP_side_train")


@pytest.mark.parametrize("gz", [False, True])
def test_itop_truncated_file(tmp_path, gz):
    a = itop_arrays()
    depth_map, _ = write_itop(tmp_path / "ITOP_side_train", a, gz=gz)
    depth_map.write_bytes(depth_map.read_bytes()[:depth_map.stat().st_size // 2])
    with pytest.raises(ValueError, match=rf"{depth_map.name}: cannot read HDF5 file"):
        load_itop(tmp_path / "ITOP_side_train")


def test_itop_not_hdf5(itop):
    labels = itop[2][1]
    labels.write_bytes(b"not an HDF5 file" * 100)
    with pytest.raises(ValueError, match=r"labels\.h5: cannot read HDF5 file"):
        load_itop(itop[0])


def test_itop_no_valid_frames(tmp_path):
    a = itop_arrays()
    a["is_valid"][:] = 0
    write_itop(tmp_path / "ITOP_side_train", a)
    with pytest.raises(ValueError, match=r"labels\.h5: no samples"):
        load_itop(tmp_path / "ITOP_side_train")


def test_itop_bad_coordinates(itop):
    with pytest.raises(ValueError, match="coordinates must be 'image' or 'world'"):
        load_itop(itop[0], coordinates="camera")


def test_itop_without_h5py_names_the_io_extra(itop, monkeypatch):
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(ImportError, match=r"h5py.*structpose\[io\]"):
        load_itop(itop[0])
