"""Communication graphs: adjacency A, Laplacian L, leader matrix B, H = L + B, schedules.

The arms talk over an undirected graph. Arm i hears arm j exactly when a_ij = 1, and
hears the command (node 0 in the paper) exactly when b_i = 1. The paper's analysis
(Sec. IV; docs/paper.md) rests on H = L + B being positive definite, which holds
exactly when every connected component of the graph holds at least one leader.

Arm ids are 1-based wherever a user sees them (messages, YAML) and 0-based in arrays.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import networkx as nx
import numpy as np

from iiwa_coop.errors import ConfigError

GRAPH_KINDS = ("ring", "path", "star", "complete", "random")
_MAX_RANDOM_DRAWS = 10_000


def named_graph_edges(
    kind: str, n_arms: int, seed: int = 0, edge_probability: float = 0.3
) -> list[tuple[int, int]]:
    """Edges (1-based, i < j, sorted) of a named connected graph on ``n_arms`` arms.

    ``star`` is centred on arm 1. ``random`` draws each of the n(n-1)/2 edges with
    ``edge_probability`` from a generator seeded with ``seed`` and draws again until the
    graph is connected.
    """
    if kind not in GRAPH_KINDS:
        raise ConfigError("topology.kind", kind, f"one of {', '.join(GRAPH_KINDS)}")
    if n_arms < 1:
        raise ConfigError("topology.n_arms", n_arms, "at least 1 arm")
    if kind == "ring" and n_arms >= 3:
        graph = nx.cycle_graph(n_arms)
    elif kind in ("ring", "path"):
        graph = nx.path_graph(n_arms)
    elif kind == "star":
        graph = nx.star_graph(n_arms - 1)
    elif kind == "complete":
        graph = nx.complete_graph(n_arms)
    else:
        graph = _random_connected_graph(n_arms, seed, edge_probability)
    return sorted((min(i, j) + 1, max(i, j) + 1) for i, j in graph.edges)


def _random_connected_graph(n_arms: int, seed: int, edge_probability: float) -> nx.Graph:
    if not 0.0 < edge_probability <= 1.0:
        raise ConfigError("topology.edge_probability", edge_probability, "a number in (0, 1]")
    rng = np.random.default_rng(seed)
    rows, cols = np.triu_indices(n_arms, k=1)
    for _ in range(_MAX_RANDOM_DRAWS):
        keep = rng.random(rows.size) < edge_probability
        graph = nx.Graph()
        graph.add_nodes_from(range(n_arms))
        graph.add_edges_from(zip(rows[keep].tolist(), cols[keep].tolist(), strict=True))
        if nx.is_connected(graph):
            return graph
    raise ConfigError(
        "topology.edge_probability",
        edge_probability,
        f"no connected graph on {n_arms} arms in {_MAX_RANDOM_DRAWS} draws; raise it",
    )


def _is_arm_id(value: object, n_arms: int) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        return False
    return bool(1 <= value <= n_arms)


MAX_LISTED_DUPLICATES = 3  # more duplicate edges than this are said in one line


def check_graph(
    n_arms: int, edges: Sequence[Sequence[int]], leaders: Sequence[int], key: str
) -> list[str]:
    """Check a user's graph (1-based ids); raise ConfigError on the first fault.

    Faults: an edge that is not a pair of arm ids in 1..n_arms, a self-loop, a leader id
    out of range, no leader at all, and a connected component without a leader (its arms
    can never learn the command, and H = L + B is singular). Returns warnings: duplicate
    edges (either orientation) and duplicate leaders.
    """
    valid_id = f"an arm id, an integer in 1..{n_arms}"
    warnings: list[str] = []
    seen_edges: set[tuple[int, int]] = set()
    duplicates: list[str] = []
    for k, edge in enumerate(edges):
        edge_key = f"{key}.edges[{k}]"
        pair = tuple(edge) if np.ndim(edge) == 1 and not isinstance(edge, str) else ()
        if len(pair) != 2 or not all(_is_arm_id(v, n_arms) for v in pair):
            raise ConfigError(edge_key, edge, f"a pair [i, j] of arm ids, integers in 1..{n_arms}")
        if pair[0] == pair[1]:
            raise ConfigError(edge_key, list(pair), "two different arms (no self-loops)")
        undirected = (min(pair), max(pair))
        if undirected in seen_edges:
            duplicates.append(f"{edge_key}: duplicate edge {list(undirected)} ignored")
        seen_edges.add(undirected)
    if len(duplicates) > MAX_LISTED_DUPLICATES:  # one line for them all
        listed = "; ".join(d.removeprefix(f"{key}.") for d in duplicates[:MAX_LISTED_DUPLICATES])
        more = len(duplicates) - MAX_LISTED_DUPLICATES
        duplicates = [
            f"{key}.edges: {len(duplicates)} duplicate edges ignored ({listed}; {more} more)"
        ]
    warnings += duplicates
    if len(leaders) == 0:
        raise ConfigError(f"{key}.leaders", list(leaders), "at least one leader arm id")
    seen_leaders: set[int] = set()
    for k, leader in enumerate(leaders):
        if not _is_arm_id(leader, n_arms):
            raise ConfigError(f"{key}.leaders[{k}]", leader, valid_id)
        if leader in seen_leaders:
            warnings.append(f"{key}.leaders[{k}]: duplicate leader {leader} ignored")
        seen_leaders.add(int(leader))
    graph = nx.Graph()
    graph.add_nodes_from(range(1, n_arms + 1))
    graph.add_edges_from(seen_edges)
    unreached = sorted(a for a in graph if graph.degree(a) == 0 and a not in seen_leaders)
    if len(unreached) > 1 or (unreached and seen_edges):
        linked = sorted(a for a in graph if graph.degree(a) > 0)
        raise ConfigError(
            f"{key}.edges",
            f"edges over arms {_id_ranges(linked)}",
            f"arms {unreached} are in no edge and no leader, so they can never learn the "
            f"command: link them (there are {n_arms} arms) or make them leaders",
        )
    for component in nx.connected_components(graph):
        if not component & seen_leaders:
            raise ConfigError(
                f"{key}.leaders",
                list(leaders),
                f"arms {sorted(component)} form a connected component with no leader and can "
                "never learn the command; make one of them a leader or link them to a leader",
            )
    return warnings


def _id_ranges(ids: list[int]) -> str:
    """``[1, 2, 3, 5]`` -> ``"1 to 3, 5"``."""
    runs: list[list[int]] = []
    for i in ids:
        if runs and i == runs[-1][-1] + 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    return ", ".join(f"{r[0]} to {r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in runs)


@dataclass(frozen=True, eq=False)
class Topology:
    """One undirected communication graph in force, with its leaders (0-based inside).

    ``edges`` are normalised to unique pairs (i, j) with i < j, sorted. ``leaders`` is
    the (N,) bool vector b. Matrices follow Sec. II-A: A (adjacency), L = D - A,
    B = diag(b), H = L + B.
    """

    n_arms: int
    edges: tuple[tuple[int, int], ...]
    leaders: np.ndarray

    def __post_init__(self) -> None:
        pairs = sorted({(min(i, j), max(i, j)) for i, j in self.edges})
        for i, j in pairs:
            if i == j or i < 0 or j >= self.n_arms:
                raise ConfigError("topology.edges", (i, j), f"0-based ids in 0..{self.n_arms - 1}")
        leaders = np.array(self.leaders, dtype=bool).reshape(-1)
        if leaders.shape != (self.n_arms,):
            raise ConfigError("topology.leaders", self.leaders, f"a ({self.n_arms},) bool vector")
        leaders.setflags(write=False)
        object.__setattr__(self, "edges", tuple((int(i), int(j)) for i, j in pairs))
        object.__setattr__(self, "leaders", leaders)

    @classmethod
    def from_config(
        cls, n_arms: int, edges_1based: Sequence[Sequence[int]], leaders_1based: Sequence[int]
    ) -> Topology:
        """Build from 1-based user ids; raises ConfigError as ``check_graph`` (key "topology")."""
        check_graph(n_arms, edges_1based, leaders_1based, "topology")
        leaders = np.zeros(n_arms, dtype=bool)
        leaders[np.asarray(leaders_1based, dtype=int) - 1] = True
        return cls(n_arms, tuple((i - 1, j - 1) for i, j in edges_1based), leaders)

    def _key(self) -> tuple[int, tuple[tuple[int, int], ...], tuple[bool, ...]]:
        return self.n_arms, self.edges, tuple(self.leaders.tolist())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Topology) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    @cached_property
    def adjacency(self) -> np.ndarray:
        """A: (N, N), a_ij = a_ji = 1 for each edge."""
        a = np.zeros((self.n_arms, self.n_arms))
        if self.edges:
            i, j = np.array(self.edges).T
            a[i, j] = a[j, i] = 1.0
        return a

    @cached_property
    def laplacian(self) -> np.ndarray:
        """L = D - A."""
        return np.diag(self.adjacency.sum(axis=1)) - self.adjacency

    @cached_property
    def leader_matrix(self) -> np.ndarray:
        """B = diag(b)."""
        return np.diag(self.leaders.astype(float))

    @cached_property
    def h_matrix(self) -> np.ndarray:
        """H = L + B."""
        return self.laplacian + self.leader_matrix

    @cached_property
    def h_diagonal(self) -> np.ndarray:
        """diag(H): arm i's number of neighbours plus b_i (what arm i knows locally)."""
        return own_weight(self.msg_dst, self.leaders)

    @cached_property
    def lambda_min_h(self) -> float:
        """Smallest eigenvalue of H; > 0 iff every connected component has a leader."""
        return float(np.linalg.eigvalsh(self.h_matrix)[0])

    @cached_property
    def _messages(self) -> np.ndarray:
        pairs = [(i, j) for i, j in self.edges] + [(j, i) for i, j in self.edges]
        return np.array(sorted(pairs), dtype=int).reshape(-1, 2)

    @property
    def msg_src(self) -> np.ndarray:
        """(2E,) sender of each directed message; every edge sends both ways."""
        return self._messages[:, 0]

    @property
    def msg_dst(self) -> np.ndarray:
        """(2E,) receiver of each directed message, aligned with ``msg_src``."""
        return self._messages[:, 1]

    def gain_condition(self, k1: float, k2: float) -> tuple[bool, str]:
        """Observer (7) convergence condition k1 < 4 k2 lambda_min(H) (docs/paper.md)."""
        lam = self.lambda_min_h
        bound = 4.0 * k2 * lam
        numbers = f"k1 = {k1:g}, 4 k2 lambda_min(H) = 4 * {k2:g} * {lam:.6g} = {bound:.6g}"
        if k1 < bound:
            return True, f"{numbers}: k1 < 4 k2 lambda_min(H) holds"
        reason = (
            "H is singular: a component of the graph has no leader"
            if lam <= 1e-12
            else "raise k2 or lower k1"
        )
        return False, f"{numbers}: k1 < 4 k2 lambda_min(H) fails ({reason})"


@dataclass(frozen=True, eq=False)
class Schedule:
    """Switching topologies: ``topologies[k]`` is in force for times_s[k] <= t < times_s[k+1]."""

    times_s: tuple[float, ...]
    topologies: tuple[Topology, ...]

    def __post_init__(self) -> None:
        times = tuple(float(t) for t in self.times_s)
        if len(times) != len(self.topologies) or not times:
            raise ConfigError(
                "topology.schedule", times, f"one start time per topology ({len(self.topologies)})"
            )
        if times[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(times)):
            raise ConfigError(
                "topology.schedule.at", list(times), "starting at 0.0 and strictly increasing"
            )
        n_arms = {topo.n_arms for topo in self.topologies}
        if len(n_arms) != 1:
            raise ConfigError("topology.schedule", sorted(n_arms), "the same n_arms in every entry")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "topologies", tuple(self.topologies))

    @property
    def n_arms(self) -> int:
        return self.topologies[0].n_arms

    def index_at(self, t_s: float) -> int:
        """Index of the last topology whose start time is <= t_s."""
        if t_s < 0.0:
            raise ValueError(f"t_s = {t_s} is before the schedule starts at 0")
        return bisect.bisect_right(self.times_s, t_s) - 1

    def at(self, t_s: float) -> Topology:
        return self.topologies[self.index_at(t_s)]

    @cached_property
    def message_pairs(self) -> np.ndarray:
        """(P, 2) the union over all topologies of directed (src, dst) pairs, sorted."""
        pairs = np.concatenate([topo._messages for topo in self.topologies])
        return np.unique(pairs, axis=0).reshape(-1, 2)

    @cached_property
    def _active_masks(self) -> tuple[np.ndarray, ...]:
        union = [tuple(p) for p in self.message_pairs.tolist()]
        masks = []
        for topo in self.topologies:
            active = {tuple(p) for p in topo._messages.tolist()}
            mask = np.array([p in active for p in union], dtype=bool)
            mask.setflags(write=False)
            masks.append(mask)
        return tuple(masks)

    def active_mask(self, k: int) -> np.ndarray:
        """(P,) which of ``message_pairs`` topology k sends."""
        return self._active_masks[k]


def own_weight(dst: np.ndarray, leaders: np.ndarray) -> np.ndarray:
    """(N,) the weight of arm i's own value in the local disagreement (7): sum_j a_ij + b_i.

    Counted from the messages actually delivered (``dst``) and the leaders actually in
    force, so it is diag(H) of what arm i hears; arm i knows it locally.
    """
    b = np.asarray(leaders, dtype=float)
    return np.bincount(np.asarray(dst, dtype=int), minlength=b.size) + b
