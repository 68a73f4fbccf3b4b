from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from iiwa_coop.comms.topology import Schedule, Topology, check_graph, named_graph_edges, own_weight
from iiwa_coop.control.disagreement import local_disagreement, local_disagreement_pair
from iiwa_coop.errors import ConfigError


def _random_topology(rng: np.random.Generator, n_arms: int, p: float) -> Topology:
    rows, cols = np.triu_indices(n_arms, k=1)
    keep = rng.random(rows.size) < p
    leaders = rng.random(n_arms) < 0.3
    return Topology(n_arms, tuple(zip(rows[keep], cols[keep], strict=True)), leaders)


def test_matrices_of_a_small_graph_match_hand_built_ones() -> None:
    # arms 1-2, 2-3, 2-4 (1-based), leader 3
    topo = Topology.from_config(4, [[1, 2], [3, 2], [2, 4]], [3])
    a = np.array([[0, 1, 0, 0], [1, 0, 1, 1], [0, 1, 0, 0], [0, 1, 0, 0]], dtype=float)
    lap = np.array([[1, -1, 0, 0], [-1, 3, -1, -1], [0, -1, 1, 0], [0, -1, 0, 1]], dtype=float)
    b = np.diag([0.0, 0.0, 1.0, 0.0])
    assert topo.edges == ((0, 1), (1, 2), (1, 3))
    np.testing.assert_array_equal(topo.leaders, [False, False, True, False])
    np.testing.assert_array_equal(topo.adjacency, a)
    np.testing.assert_array_equal(topo.laplacian, lap)
    np.testing.assert_array_equal(topo.leader_matrix, b)
    np.testing.assert_array_equal(topo.h_matrix, lap + b)
    np.testing.assert_array_equal(topo.h_diagonal, [1.0, 3.0, 2.0, 1.0])
    messages = set(zip(topo.msg_src.tolist(), topo.msg_dst.tolist(), strict=True))
    assert messages == {(0, 1), (1, 0), (1, 2), (2, 1), (1, 3), (3, 1)}


@pytest.mark.parametrize("seed", range(12))
def test_lambda_min_h_is_positive_iff_every_component_has_a_leader(seed: int) -> None:
    rng = np.random.default_rng(seed)
    topo = _random_topology(rng, n_arms=int(rng.integers(2, 12)), p=0.25)
    graph = nx.Graph()
    graph.add_nodes_from(range(topo.n_arms))
    graph.add_edges_from(topo.edges)
    h = nx.laplacian_matrix(graph, nodelist=range(topo.n_arms)).toarray() + np.diag(topo.leaders)
    assert topo.lambda_min_h == pytest.approx(np.linalg.eigvalsh(h)[0], abs=1e-12)
    every_component_led = all(topo.leaders[list(c)].any() for c in nx.connected_components(graph))
    assert (topo.lambda_min_h > 1e-9) == every_component_led


def test_a_component_without_leader_makes_h_singular() -> None:
    topo = Topology(4, ((0, 1), (2, 3)), np.array([True, False, False, False]))
    assert topo.lambda_min_h == pytest.approx(0.0, abs=1e-12)
    ok, message = topo.gain_condition(5.0, 20.0)
    assert not ok
    assert "no leader" in message


@pytest.mark.parametrize(
    ("kind", "n_arms", "n_edges"),
    [
        ("ring", 10, 10),
        ("ring", 2, 1),
        ("ring", 1, 0),
        ("path", 10, 9),
        ("star", 7, 6),
        ("complete", 6, 15),
    ],
)
def test_named_graphs_have_the_right_edges_and_are_connected(
    kind: str, n_arms: int, n_edges: int
) -> None:
    edges = named_graph_edges(kind, n_arms)
    assert len(edges) == n_edges == len(set(edges))
    assert all(1 <= i < j <= n_arms for i, j in edges)
    graph = nx.Graph(edges)
    graph.add_nodes_from(range(1, n_arms + 1))
    assert nx.is_connected(graph)
    if kind == "star":
        assert all(i == 1 for i, _ in edges)


def test_random_graph_is_connected_and_seeded() -> None:
    edges = named_graph_edges("random", 15, seed=3, edge_probability=0.15)
    graph = nx.Graph(edges)
    graph.add_nodes_from(range(1, 16))
    assert nx.is_connected(graph)
    assert edges == named_graph_edges("random", 15, seed=3, edge_probability=0.15)
    assert edges != named_graph_edges("random", 15, seed=4, edge_probability=0.15)


def test_named_graph_rejects_unknown_kind_and_bad_probability() -> None:
    with pytest.raises(ConfigError, match="one of ring, path, star, complete, random"):
        named_graph_edges("tree", 5)
    with pytest.raises(ConfigError, match="edge_probability"):
        named_graph_edges("random", 5, edge_probability=0.0)


@pytest.mark.parametrize(
    ("edges", "leaders", "key", "fragment"),
    [
        ([[1, 2], [2, 3], [3, 4], [4, 7]], [1], "scn.topology.edges[3]", "integers in 1..5"),
        ([[1, 2], [0, 2]], [1], "scn.topology.edges[1]", "integers in 1..5"),
        ([[1, 2], [1, 2, 3]], [1], "scn.topology.edges[1]", "a pair"),
        ([[1, 2], [2.0, 3]], [1], "scn.topology.edges[1]", "a pair"),
        ([[1, 2], [3, 3]], [1], "scn.topology.edges[1]", "no self-loops"),
        ([[1, 2]], [], "scn.topology.leaders", "at least one leader"),
        ([[1, 2]], [1, 2, 6], "scn.topology.leaders[2]", "integer in 1..5"),
        ([[1, 2], [2, 3], [4, 5]], [2], "scn.topology.leaders", r"arms \[4, 5\]"),
        ([[1, 2], [2, 3], [3, 4]], [2], "scn.topology.edges", r"arms \[5\] are in no edge"),
    ],
)
def test_check_graph_errors_name_key_and_arms(
    edges: list, leaders: list, key: str, fragment: str
) -> None:
    with pytest.raises(ConfigError, match=fragment) as info:
        check_graph(5, edges, leaders, "scn.topology")
    assert info.value.key == key


def test_check_graph_warns_on_duplicates_and_accepts_valid_graph() -> None:
    assert check_graph(4, [[1, 2], [2, 3], [3, 4]], [1], "t") == []
    warnings = check_graph(4, [[1, 2], [2, 3], [2, 1], [3, 4]], [1, 4, 1], "t")
    assert len(warnings) == 2
    assert warnings[0].startswith("t.edges[2]: duplicate edge [1, 2]")
    assert warnings[1].startswith("t.leaders[2]: duplicate leader 1")


def test_topology_normalises_edges_and_compares_by_value() -> None:
    a = Topology(3, ((2, 1), (0, 1), (1, 0)), np.array([1, 0, 0]))
    b = Topology.from_config(3, [[1, 2], [2, 3]], [1])
    assert a.edges == ((0, 1), (1, 2))
    assert a == b
    assert hash(a) == hash(b)
    assert a != Topology.from_config(3, [[1, 2], [2, 3]], [2])
    with pytest.raises(ConfigError):
        Topology(3, ((0, 3),), np.ones(3, dtype=bool))
    with pytest.raises(ConfigError):
        Topology(3, ((0, 1),), np.ones(2, dtype=bool))


def test_gain_condition_reports_the_numbers() -> None:
    topo = Topology.from_config(3, [[1, 2], [2, 3]], [1])
    lam = topo.lambda_min_h
    k2 = 20.0
    ok, message = topo.gain_condition(4.0 * k2 * lam * 0.99, k2)
    assert ok
    assert f"{4.0 * k2 * lam:.6g}" in message
    ok, message = topo.gain_condition(4.0 * k2 * lam * 1.01, k2)
    assert not ok
    assert "fails" in message


def _two_topologies() -> Schedule:
    first = Topology.from_config(4, [[1, 2], [2, 3], [3, 4]], [1])
    second = Topology.from_config(4, [[1, 3], [2, 3], [2, 4]], [4])
    return Schedule((0.0, 5.0), (first, second))


@pytest.mark.parametrize(
    ("t_s", "index"),
    [(0.0, 0), (2.0, 0), (5.0 - 1e-9, 0), (5.0, 1), (5.0 + 1e-9, 1), (1e3, 1)],
)
def test_schedule_at_and_around_switch(t_s: float, index: int) -> None:
    schedule = _two_topologies()
    assert schedule.index_at(t_s) == index
    assert schedule.at(t_s) is schedule.topologies[index]


def test_schedule_message_pairs_union_and_masks() -> None:
    schedule = _two_topologies()
    pairs = [tuple(p) for p in schedule.message_pairs.tolist()]
    assert pairs == sorted(set(pairs))
    for k, topo in enumerate(schedule.topologies):
        active = {p for p, on in zip(pairs, schedule.active_mask(k), strict=True) if on}
        assert active == set(zip(topo.msg_src.tolist(), topo.msg_dst.tolist(), strict=True))
    union = set()
    for topo in schedule.topologies:
        union |= set(zip(topo.msg_src.tolist(), topo.msg_dst.tolist(), strict=True))
    assert set(pairs) == union
    with pytest.raises(ValueError):
        schedule.index_at(-0.1)


@pytest.mark.parametrize(
    "times",
    [(0.0,), (1.0, 5.0), (0.0, 0.0)],
)
def test_schedule_rejects_bad_times(times: tuple[float, ...]) -> None:
    topo = Topology.from_config(2, [[1, 2]], [1])
    with pytest.raises(ConfigError):
        Schedule(times, (topo, topo))


def test_schedule_rejects_mixed_arm_counts() -> None:
    with pytest.raises(ConfigError, match="same n_arms"):
        Schedule(
            (0.0, 1.0),
            (Topology.from_config(2, [[1, 2]], [1]), Topology.from_config(3, [[1, 2]], [1, 3])),
        )


@pytest.mark.parametrize("dim", [1, 3])
def test_local_disagreement_equals_kronecker_form(dim: int) -> None:
    rng = np.random.default_rng(7)
    topo = _random_topology(rng, n_arms=9, p=0.4)
    own = rng.normal(size=(9, dim))
    reference = rng.normal(size=dim)
    got = local_disagreement(own, own[topo.msg_src], topo.msg_dst, topo.leaders, reference)
    eye = np.eye(dim)
    want = np.kron(topo.h_matrix, eye) @ own.ravel() - np.kron(topo.leader_matrix, eye) @ np.tile(
        reference, 9
    )
    np.testing.assert_allclose(got.ravel(), want, atol=1e-12)
    per_arm_reference = np.tile(reference, (9, 1))
    got_rows = local_disagreement(
        own, own[topo.msg_src], topo.msg_dst, topo.leaders.astype(float), per_arm_reference
    )
    np.testing.assert_allclose(got_rows, got, atol=1e-12)


def test_local_disagreement_row_ignores_non_neighbours_and_hidden_reference() -> None:
    topo = Topology.from_config(5, named_graph_edges("path", 5), [1])
    rng = np.random.default_rng(2)
    own = rng.normal(size=(5, 3))
    reference = np.vstack([rng.normal(size=3), np.full((4, 3), np.nan)])  # only arm 1 sees it
    base = local_disagreement(own, own[topo.msg_src], topo.msg_dst, topo.leaders, reference)
    assert np.all(np.isfinite(base))
    moved = own.copy()
    moved[4] += 10.0  # arm 5 is no neighbour of arms 1..3
    got = local_disagreement(moved, moved[topo.msg_src], topo.msg_dst, topo.leaders, reference)
    np.testing.assert_array_equal(got[:3], base[:3])
    assert not np.allclose(got[3:], base[3:])


def test_local_disagreement_uses_received_not_own_copy() -> None:
    topo = Topology.from_config(3, [[1, 2], [2, 3]], [1])
    own = np.zeros((3, 1))
    received = np.zeros((topo.msg_src.size, 1))
    into_arm_2_from_3 = np.flatnonzero((topo.msg_src == 2) & (topo.msg_dst == 1))
    received[into_arm_2_from_3] = 1.0  # a stale or delayed value as delivered
    got = local_disagreement(own, received, topo.msg_dst, topo.leaders, np.zeros(1))
    np.testing.assert_array_equal(got[:, 0], [0.0, -1.0, 0.0])


def test_own_weight_is_the_diagonal_of_h_for_what_is_delivered() -> None:
    rng = np.random.default_rng(5)
    topo = _random_topology(rng, n_arms=8, p=0.4)
    np.testing.assert_array_equal(own_weight(topo.msg_dst, topo.leaders), np.diag(topo.h_matrix))
    everyone = np.ones(8, dtype=bool)  # a centralised run: B = I
    np.testing.assert_array_equal(
        own_weight(topo.msg_dst, everyone), topo.adjacency.sum(axis=1) + 1.0
    )
    own = rng.normal(size=(8, 2))
    dst, received = topo.msg_dst[::2], own[topo.msg_src[::2]]  # half the messages dropped
    with_own = local_disagreement(own, received, dst, topo.leaders, np.zeros(2))
    without_own = local_disagreement(np.zeros_like(own), received, dst, topo.leaders, np.zeros(2))
    weight = own_weight(dst, topo.leaders)
    np.testing.assert_allclose(with_own - without_own, weight[:, None] * own, atol=1e-12)


def _bincount_disagreement(own, received, dst, leaders, reference):
    """The array form of local_disagreement (np.bincount over the messages)."""
    n_arms, dim = own.shape
    in_degree = np.bincount(dst, minlength=n_arms).astype(float)
    slots = (dst[:, None] * dim + np.arange(dim)).ravel()
    received_sum = np.bincount(slots, weights=received.ravel(), minlength=n_arms * dim)
    b = np.asarray(leaders, dtype=float)[:, None]
    leader_term = b * np.where(b != 0.0, own - reference, 0.0)
    return in_degree[:, None] * own - received_sum.reshape(n_arms, dim) + leader_term


def test_compiled_disagreements_equal_the_array_form_to_the_bit() -> None:
    rng = np.random.default_rng(11)
    for trial in range(40):
        n_arms = int(rng.integers(2, 25))
        topo = _random_topology(rng, n_arms, p=0.3)
        keep = rng.random(topo.msg_dst.size) < 0.8  # some messages lost
        dst = topo.msg_dst[keep]
        own_a, own_b = rng.normal(size=(n_arms, 3)), rng.normal(size=(n_arms, 3))
        rec_a, rec_b = rng.normal(size=(dst.size, 3)), rng.normal(size=(dst.size, 3))
        ref = rng.normal(size=3) if trial % 2 else rng.normal(size=(n_arms, 3))
        want_a = _bincount_disagreement(own_a, rec_a, dst, topo.leaders, ref)
        want_b = _bincount_disagreement(own_b, rec_b, dst, topo.leaders, ref)
        np.testing.assert_array_equal(
            local_disagreement(own_a, rec_a, dst, topo.leaders, ref), want_a
        )
        as_float = topo.leaders.astype(float)
        np.testing.assert_array_equal(local_disagreement(own_a, rec_a, dst, as_float, ref), want_a)
        got_a, got_b, weight = local_disagreement_pair(
            own_a, rec_a, ref, own_b, rec_b, ref, dst, topo.leaders
        )
        np.testing.assert_array_equal(got_a, want_a)
        np.testing.assert_array_equal(got_b, want_b)
        np.testing.assert_array_equal(weight, own_weight(dst, topo.leaders))


def test_a_message_to_no_arm_is_refused() -> None:
    own = np.zeros((3, 3))
    for dst in (np.array([0, 3]), np.array([-1, 1])):
        with pytest.raises(ValueError, match=r"outside arms 0\.\.2"):
            local_disagreement(own, np.zeros((2, 3)), dst, np.ones(3, bool), np.zeros(3))
        with pytest.raises(ValueError, match=r"outside arms 0\.\.2"):
            local_disagreement_pair(
                own,
                np.zeros((2, 3)),
                np.zeros(3),
                own,
                np.zeros((2, 3)),
                np.zeros(3),
                dst,
                np.ones(3, bool),
            )
