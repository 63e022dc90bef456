import pickle

import numpy as np
import pytest
from sklearn.base import clone

from structpose.skeleton import ITOP, K2HGD, Skeleton


def test_k2hgd_is_the_paper_tree():
    assert K2HGD.n_joints == 19
    assert K2HGD.names[K2HGD.root] == "Head"
    parent = {K2HGD.names[c]: K2HGD.names[p] for c, p in K2HGD.edges}
    assert parent["Neck"] == "Head"
    assert parent["UpperSpine"] == "Neck" and parent["DownSpine"] == "MiddleSpine"
    assert parent["RightShoulder"] == parent["LeftShoulder"] == "Neck"
    assert parent["RightHand"] == "RightWrist" and parent["LeftFoot"] == "LeftKnee"
    assert parent["RightHip"] == parent["LeftHip"] == "DownSpine"


@pytest.mark.parametrize("skeleton", [K2HGD, ITOP])
def test_edges_run_leaves_to_root(skeleton):
    edges = skeleton.edges
    assert edges.shape == (skeleton.n_joints - 1, 2)
    assert sorted(edges[:, 0].tolist()) == sorted(set(range(skeleton.n_joints)) - {skeleton.root})
    seen_as_child = set()
    for child, parent in edges:
        # a joint's own edge to its parent comes after all edges of its children
        assert all(c in seen_as_child for c in skeleton.children(child))
        seen_as_child.add(child)
    np.testing.assert_array_equal(skeleton.parents[edges[:, 0]], edges[:, 1])


@pytest.mark.parametrize("skeleton", [K2HGD, ITOP])
def test_order_puts_parents_first(skeleton):
    position = {k: i for i, k in enumerate(skeleton.order)}
    assert skeleton.order[0] == skeleton.root
    for child, parent in skeleton.edges:
        assert position[parent] < position[child]


def test_flip_permutation_swaps_left_and_right():
    perm = K2HGD.flip_permutation
    names = K2HGD.names
    for k, name in enumerate(names):
        flipped = names[perm[k]]
        if name.startswith("Right"):
            assert flipped == "Left" + name[5:]
        elif name.startswith("Left"):
            assert flipped == "Right" + name[4:]
        else:
            assert flipped == name
    np.testing.assert_array_equal(perm[perm], np.arange(19))


def test_itop_order():
    assert ITOP.n_joints == 15
    assert ITOP.names[8] == "Torso" and ITOP.parents[ITOP.index("RightHip")] == 8


def test_torso_diameter_conventions():
    joints = np.zeros((19, 2))
    joints[K2HGD.index("Neck")] = [10, 0]
    joints[K2HGD.index("RightHip")] = [6, 30]
    joints[K2HGD.index("LeftHip")] = [14, 30]
    joints[K2HGD.index("RightShoulder")] = [0, 0]
    assert K2HGD.torso_diameter(joints) == pytest.approx(30.0)
    assert K2HGD.torso_diameter(joints, "shoulder-hip") == pytest.approx(np.hypot(14, 30))
    explicit = K2HGD.torso_diameter(joints[None], (["Neck"], ["LeftHip"]))
    np.testing.assert_allclose(explicit, [np.hypot(4, 30)])


@pytest.mark.parametrize("parents, message", [
    ([-1, 0, 5], "must lie in"),
    ([-1, -1, 0], "exactly one root"),
    ([0, 0, 1], "exactly one root"),
    ([-1, 2, 1], "cycle"),
    ([-1, 0], "length"),
])
def test_invalid_trees_are_refused(parents, message):
    with pytest.raises(ValueError, match=message):
        Skeleton(["a", "b", "c"], parents)


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="unknown joint 'x'"):
        Skeleton(["a", "b"], [-1, 0], flip_pairs=[("a", "x")])
    with pytest.raises(ValueError, match="unique"):
        Skeleton(["a", "a"], [-1, 0])
    with pytest.raises(ValueError, match="unknown torso convention"):
        K2HGD.torso_diameter(np.zeros((19, 2)), "nope")


@pytest.mark.parametrize("flip_pairs, message", [
    ([("a", "b"), ("b", "c")], "joint 'b' appears in two pairs"),    # gave [1, 2, 1]
    ([("a", "b"), ("b", "a")], "appears in two pairs"),
    ([("b", "b")], "with itself"),
    ([("a", "z")], "unknown joint 'z'"),
    ([(0, 3)], "out of range"),
    ([("a",)], "pairs"),
])
def test_overlapping_or_invalid_flip_pairs_are_refused(flip_pairs, message):
    with pytest.raises(ValueError, match=message) as info:
        Skeleton(["a", "b", "c"], [-1, 0, 0], flip_pairs=flip_pairs)
    assert "flip_pairs" in str(info.value)


def test_flip_permutation_is_an_involution():
    skeleton = Skeleton(["a", "b", "c", "d"], [-1, 0, 0, 1], flip_pairs=[("b", "c"), (0, 3)])
    np.testing.assert_array_equal(skeleton.flip_permutation, [3, 2, 1, 0])


@pytest.mark.parametrize("torso", [{"t": ((), ("a",))}, {"t": (("a",), [])}, {"t": ("a", ("b",))}])
def test_empty_or_malformed_torso_groups_are_refused(torso):
    with pytest.raises(ValueError, match=r"torso\['t'\]"):
        Skeleton(["a", "b"], [-1, 0], torso=torso)


def test_empty_explicit_torso_group_is_refused_not_nan():
    with pytest.raises(ValueError, match="torso: a torso group has no joints"):
        K2HGD.torso_diameter(np.zeros((1, 19, 2)), ((), ("Neck",)))


def test_value_semantics():
    assert pickle.loads(pickle.dumps(K2HGD)) == K2HGD
    assert hash(pickle.loads(pickle.dumps(ITOP))) == hash(ITOP)
    assert K2HGD != ITOP
    assert clone(K2HGD, safe=False) == K2HGD
    with pytest.raises(ValueError):
        K2HGD.edges[0, 0] = 3
