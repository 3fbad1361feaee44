"""Match one session against the current map: REACT's cluster matching and travel-distance assignment.

The steps, for each semantic class:

1. Cluster the session's observations (``matcher.clustering``).
2. Match session clusters to map clusters one-to-one by visual difference ``V = ||f_k - f_l||``: only pairs
   with ``V <= γ`` qualify; among them as many pairs as possible, then the least total V (linear sum
   assignment). A map cluster left over that is within γ of both a matched session cluster and that
   cluster's map partner is merged into the partner (``cluster_merges``): the session showed that the map
   had split one kind of object in two, and its objects become candidates too.
3. Inside each matched pair, assign observations to the pair's objects (present, absent and unobserved alike,
   so a returning object gets its identity back) by minimum total travel distance, as many as the
   ``max_travel_distance`` gate allows.
4. Class only: observations without an embedding, and objects whose cluster has none, cannot be compared by
   looks; they are assigned among the remaining observations and objects of their class by travel distance.
5. react-sg, when ``in_place_radius`` is set: an observation left over that stands where a free object of its
   class stood, looking like it within ``in_place_factor`` γ, is that object (seen from other sides, not moved).
6. react-sg, when ``rematch_factor`` is set: an observation still left over is a free object of its class that
   looks like it within ``rematch_factor`` γ, by least travel: any such object for classes without an
   Absent/New cost, and for every class an absent object that is its nearest look-alike of the class (one
   session split identical mugs into clusters of their own; a unique object came back elsewhere).
7. Observations left over are new objects, joining their matched map cluster when there was one (they inherit
   its shared attributes), else a new cluster. Objects left over are absent, or unobserved when a covered
   region is given and they lie outside it.

Inputs are sorted by id before anything else, and every tie is broken by that order, so shuffling the input
never changes the change set.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from matcher.assignment import assign_pairs, nearby_assignment
from matcher.clustering import IndexCluster, cluster_prepared, pairwise_distances
from matcher.geometry import median_extent, size_differences
from matcher.novelty import split_variants
from matcher.travel import EuclideanTravel, TravelMetric
from matcher.types import (
    ChangeSet,
    ClusterUpdate,
    CoveredRegion,
    Decision,
    DecisionKind,
    FloatArray,
    MapState,
    Match,
    MatchParameters,
    NewObject,
    ObjectState,
    Observation,
)
from matcher.validation import IntArray, PreparedMap, PreparedObservations, prepare_map, prepare_observations
from matcher.whitening import Whitening, fit_whitening


def match_session(
    observations: Sequence[Observation],
    map_state: MapState,
    params: MatchParameters | None = None,
    *,
    covered_region: CoveredRegion | None = None,
    travel: TravelMetric | None = None,
) -> ChangeSet:
    """Match one session's observations against the current map with REACT; returns the change set.

    ``params`` defaults to ``MatchParameters()``. ``covered_region`` marks objects outside it unobserved
    instead of absent. ``travel`` measures D (default: Euclidean, xy only when ``params.planar``); pass a
    ``PlacesGraph`` for shortest paths through the session's places layer. An empty map makes every
    observation new; an empty session changes every present object in the covered region to absent.
    """
    params = params or MatchParameters()
    prepared = prepare_observations(observations)
    regulariser = params.whitening_in_use()
    if regulariser is not None and prepared.views is not None:
        whitening = fit_whitening(prepared.views, regulariser)
        if whitening is not None and _dims_agree(map_state, prepared.dim):
            return _match_whitened(observations, map_state, params, whitening, covered_region, travel)
    return _match_prepared(prepared, map_state, params, covered_region, travel)


def _dims_agree(map_state: MapState, dim: int | None) -> bool:
    """Whether every embedding of the map has the session's dimension (else the plain path reports it)."""
    vectors = [o.embedding for o in map_state.objects] + [c.embedding for c in map_state.clusters]
    return dim is not None and all(np.asarray(v).shape == (dim,) for v in vectors if v is not None)


def _match_whitened(
    observations: Sequence[Observation],
    map_state: MapState,
    params: MatchParameters,
    whitening: Whitening,
    covered_region: CoveredRegion | None,
    travel: TravelMetric | None,
) -> ChangeSet:
    """REACT on whitened, σ-scaled embeddings with γ in units of σ; cluster embeddings come back unwhitened."""

    # Every node, object and cluster embedding in one product (Whitening.apply_each), split back in this order.
    n, m = len(observations), len(map_state.objects)
    white = whitening.apply_each(
        [o.embedding for o in observations]
        + [o.embedding for o in map_state.objects]
        + [c.embedding for c in map_state.clusters]
    )
    # Views are read again only by view novelty; without it, whitening them (most of this function's time in
    # an online session of 1,000 views) would change nothing.
    keep_views = params.novelty_ratio_in_use() is not None
    white_obs = [
        replace(
            o,
            embedding=white[i],
            view_embeddings=(
                whitening.apply(np.asarray(o.view_embeddings)) if keep_views and o.view_embeddings is not None else None
            ),
        )
        for i, o in enumerate(observations)
    ]
    white_map = MapState(
        objects=tuple(replace(o, embedding=white[n + i]) for i, o in enumerate(map_state.objects)),
        clusters=tuple(replace(c, embedding=white[n + m + i]) for i, c in enumerate(map_state.clusters)),
    )
    gamma = params.calibrated_threshold if params.calibrated_threshold is not None else params.visual_threshold
    inner = replace(params, visual_threshold=gamma, whitening=None)
    result = _match_prepared(prepare_observations(white_obs), white_map, inner, covered_region, travel)
    unwhite = whitening.invert_each([u.embedding for u in result.clusters])
    clusters = tuple(replace(u, embedding=e) for u, e in zip(result.clusters, unwhite, strict=True))
    return replace(result, clusters=clusters, visual_scale=whitening.scale)


def _match_prepared(
    prepared: PreparedObservations,
    map_state: MapState,
    params: MatchParameters,
    covered_region: CoveredRegion | None,
    travel: TravelMetric | None,
) -> ChangeSet:
    prepared_map = prepare_map(map_state, dim=prepared.dim, dim_source=prepared.dim_source)
    metric = travel if travel is not None else EuclideanTravel(planar=params.planar)
    run = _Run(prepared, prepared_map, params, metric)
    groups = cluster_prepared(prepared, params.visual_threshold, size_tolerance=params.size_tolerance_in_use())
    novelty = params.novelty_ratio_in_use()
    if novelty is not None:
        groups, run.novelty = split_variants(groups, prepared, novelty)
    run.match_clusters(groups)
    run.assign_within_clusters(groups)
    run.assign_by_class()
    run.assign_in_place()
    run.rematch_leftovers()
    return run.change_set(groups, covered_region)


@dataclass
class _Run:
    """Working state of one ``match_session`` call; indices refer to the prepared (sorted) inputs."""

    obs: PreparedObservations
    map: PreparedMap
    params: MatchParameters
    travel: TravelMetric
    # Per observation: the object it matched (-1: none), the travel distance, how it was decided.
    matched_object: IntArray = field(init=False)
    travel_distance: FloatArray = field(init=False)
    by_class_only: np.ndarray = field(init=False)
    # Per object: taken by some observation.
    taken: np.ndarray = field(init=False)
    # Session cluster index -> (map cluster index, V).
    partner: dict[int, tuple[int, float]] = field(default_factory=dict)
    # Map cluster index -> the map cluster it is merged into.
    merged_into: dict[int, int] = field(default_factory=dict)
    objects_of_cluster: list[list[int]] = field(init=False)
    # react-sg audit, per observation: size difference to its object (or the nearest candidate when left
    # new), the unmatched cost its assignment used, and the nearest candidate's travel distance (NaN: none).
    size_difference: FloatArray = field(init=False)
    unmatched_cost: FloatArray = field(init=False)
    nearest_travel: FloatArray = field(init=False)
    novelty: FloatArray = field(init=False)
    # Session clusters that had a map cluster within γ which only the size cue turned down.
    size_blocked: set[int] = field(default_factory=set)
    # Observations matched by the in-place step (they stand where their object stood) -> their V to it.
    in_place: dict[int, float] = field(default_factory=dict)
    # Observation index -> its look distance to the object the last rematch gave it.
    rematched: dict[int, float] = field(default_factory=dict)
    # Class -> its Absent/New cost (None: off), worked out once per class.
    class_costs: dict[str, float | None] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.obs.observations)
        self.matched_object = np.full(n, -1, dtype=np.intp)
        self.travel_distance = np.full(n, np.nan)
        self.by_class_only = np.zeros(n, dtype=bool)
        self.taken = np.zeros(len(self.map.objects), dtype=bool)
        self.size_difference = np.full(n, np.nan)
        self.unmatched_cost = np.full(n, np.nan)
        self.nearest_travel = np.full(n, np.nan)
        self.novelty = np.full(n, np.nan)
        self.objects_of_cluster = [[] for _ in self.map.clusters]
        for i, c in enumerate(self.map.object_cluster.tolist()):
            self.objects_of_cluster[c].append(i)

    def _unmatched_cost(self, label: str) -> float | None:
        """The Absent/New cost of class ``label`` (None: off), its size judged from the class's own boxes."""
        if label not in self.class_costs:
            extent = None
            if self.params.unmatched_cost_large is not None:
                sides = [
                    e[rows, :3].max(axis=1)
                    for e, rows in (
                        (self.obs.extents, self.obs.by_class.get(label, [])),
                        (self.map.extents, self.map.objects_by_class.get(label, [])),
                    )
                    if e is not None and len(rows)
                ]
                known = np.concatenate(sides) if sides else np.empty(0)
                known = known[np.isfinite(known)]
                extent = float(np.median(known)) if known.size else None
            self.class_costs[label] = self.params.unmatched_cost_for(label, extent)
        return self.class_costs[label]

    def _gate(self, distances: FloatArray) -> np.ndarray:
        """Which pairs the maximum travel distance allows (all finite ones without a gate)."""
        gate = self.params.max_travel_distance
        allowed: np.ndarray = np.isfinite(distances)
        if gate is not None:
            allowed &= distances <= gate
        return allowed

    def match_clusters(self, groups: Sequence[IndexCluster]) -> None:
        """Step 2: session clusters to map clusters of the same class by V <= γ, one-to-one; then merges."""
        gamma = self.params.visual_threshold
        by_class: dict[str, list[int]] = {}
        for g, group in enumerate(groups):
            by_class.setdefault(group.semantic_label, []).append(g)
        for label, members in by_class.items():
            map_clusters = self.map.clusters_by_class.get(label, [])
            visual = [c for c in map_clusters if self.map.cluster_row[c] >= 0]
            plain = [c for c in map_clusters if self.map.cluster_row[c] < 0]
            looked = [g for g in members if groups[g].embedding is not None]
            for g in members:
                # A class-only session cluster shares nothing visual; its new members join the class's
                # image-less map cluster, if there is one, so plain sessions do not multiply clusters.
                if groups[g].embedding is None and plain:
                    self.partner[g] = (plain[0], float("nan"))
            if not looked or not visual:
                continue
            session_emb = np.stack([e for g in looked if (e := groups[g].embedding) is not None])
            map_emb = self.map.cluster_embeddings[self.map.cluster_row[visual]]
            v = pairwise_distances(session_emb, map_emb)
            within = v <= gamma
            size_ok = self._cluster_sizes_compatible(groups, looked, visual)
            if size_ok is not None:
                blocked = (within & ~size_ok).any(axis=1)
                self.size_blocked.update(looked[r] for r in np.flatnonzero(blocked).tolist())
                within &= size_ok
            rows, cols = assign_pairs(v, within)
            for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
                self.partner[looked[r]] = (visual[c], float(v[r, c]))
            matched_cols = set(cols.tolist())
            col_of_row = dict(zip(rows.tolist(), cols.tolist(), strict=True))
            if len(matched_cols) == len(visual) or not col_of_row:
                continue
            between: np.ndarray | None = None
            for c in range(len(visual)):
                if c in matched_cols or not within[:, c].any():
                    continue
                if between is None:
                    between = pairwise_distances(map_emb, map_emb)
                best: tuple[float, int] | None = None
                for r, partner_col in col_of_row.items():
                    if within[r, c] and between[partner_col, c] <= gamma:
                        best = min(best, (float(v[r, c]), r)) if best else (float(v[r, c]), r)
                if best is not None:
                    self.merged_into[visual[c]] = visual[col_of_row[best[1]]]

    def _cluster_sizes_compatible(
        self, groups: Sequence[IndexCluster], looked: list[int], visual: list[int]
    ) -> np.ndarray | None:
        """Which session cluster (rows) and map cluster (columns) pairs are of one size; None: cue off.

        A cluster's size is the median extent of its members; a cluster whose members have no box matches any.
        """
        tolerance = self.params.size_tolerance_in_use()
        if tolerance is None or self.obs.extents is None or self.map.extents is None:
            return None
        session = np.stack([median_extent(self.obs.extents[list(groups[g].members)]) for g in looked])
        mapped = np.stack([median_extent(self.map.extents[self.objects_of_cluster[c]]) for c in visual])
        compatible: np.ndarray = size_differences(session, mapped) <= tolerance
        return compatible

    def assign_within_clusters(self, groups: Sequence[IndexCluster]) -> None:
        """Step 3: inside each matched cluster pair, minimum total travel distance."""
        absorbed: dict[int, list[int]] = {}
        for source, target in self.merged_into.items():
            absorbed.setdefault(target, []).append(source)
        for g, (c, _) in self.partner.items():
            if groups[g].embedding is None:
                continue
            rows = np.asarray(groups[g].members, dtype=np.intp)
            cols_list = list(self.objects_of_cluster[c])
            for extra in sorted(absorbed.get(c, [])):
                cols_list.extend(self.objects_of_cluster[extra])
            if not cols_list:
                continue
            cols = np.asarray(sorted(cols_list), dtype=np.intp)
            self._assign(rows, cols, groups[g].semantic_label, class_only=False)

    def leftovers(
        self, *, row_ok: Callable[[int], bool] = lambda k: True, col_ok: Callable[[int], bool] = lambda i: True
    ) -> Iterator[tuple[str, IntArray, IntArray]]:
        """Per class: its observations not yet matched and its objects not yet taken (each further filtered), where
        both are left; the later steps assign among these."""
        for label, indices in self.obs.by_class.items():
            objects = self.map.objects_by_class.get(label, [])
            if not objects:
                continue
            rows = np.asarray([k for k in indices if self.matched_object[k] < 0 and row_ok(k)], dtype=np.intp)
            cols = np.asarray([i for i in objects if not self.taken[i] and col_ok(i)], dtype=np.intp)
            if rows.size and cols.size:
                yield label, rows, cols

    def assign_by_class(self) -> None:
        """Step 4: what cannot be compared by looks is assigned by class and travel distance alone."""
        for label, rows, cols in self.leftovers():
            row_plain = self.obs.embedding_row[rows] < 0
            col_plain = self.map.cluster_row[self.map.object_cluster[cols]] < 0
            if not row_plain.any() and not col_plain.any():
                continue
            self._assign(rows, cols, label, class_only=True, allowed=(row_plain, col_plain))

    def assign_in_place(self) -> None:
        """react-sg: an observation left over that stands where a free object of its class stood is that object,
        when the two look alike within ``in_place_factor`` times γ.

        Cluster matching compares the medians of views from all sides; an object that did not move but was seen
        from other sides (a table, a bin against a wall) can land just beyond γ and split into Absent + New,
        while travel says it never left. Pairs are within ``in_place_radius`` metres and assigned by least total
        travel, like step 3. With ``in_place_size_tolerance`` both boxes must be known and agree: a replacement
        of another size standing where the old one stood is not the old one.
        """
        radius = self.params.in_place_radius_in_use()
        if radius is None:
            return
        limit = self.params.in_place_factor * self.params.visual_threshold
        tolerance = self.params.in_place_size_tolerance
        if tolerance is not None and (self.obs.extents is None or self.map.extents is None):
            return
        objects = self.map.objects
        for _label, rows, cols in self.leftovers(
            row_ok=lambda k: bool(self.obs.embedding_row[k] >= 0),
            col_ok=lambda i: objects[i].state == ObjectState.PRESENT and objects[i].embedding is not None,
        ):
            distances = self.travel.pairwise(self.obs.positions[rows], self.map.positions[cols])
            ok = self._gate(distances) & (distances <= radius)
            if not ok.any():
                continue
            looks = self._object_looks(rows, cols.tolist())
            ok &= looks <= limit
            if tolerance is not None and self.obs.extents is not None and self.map.extents is not None:
                session_boxes, map_boxes = self.obs.extents[rows], self.map.extents[cols]
                session_known = np.asarray(np.isfinite(session_boxes[:, :3]).all(axis=1), dtype=bool)
                map_known = np.asarray(np.isfinite(map_boxes[:, :3]).all(axis=1), dtype=bool)
                ok &= session_known[:, None] & map_known[None, :]
                ok &= size_differences(session_boxes, map_boxes) <= tolerance
            r, c = assign_pairs(distances, ok)
            k = self._take(rows[r], cols[c], distances[r, c])
            self.in_place.update(zip(k.tolist(), looks[r, c].tolist(), strict=True))

    def rematch_leftovers(self) -> None:
        """react-sg: an observation still left over is a free object of its class whose own looks are within
        ``rematch_factor`` times γ of its own (``MatchParameters.rematch_factor``).

        First, for classes without an Absent/New cost (small objects, which travel between tables), among every
        free object of the class (present, absent or unobserved) by least total travel with boxes that agree;
        then, for every class and at any travel, an absent object that is the observation's nearest look-alike
        among all objects of its class, taken ones included: a unique object that left may come back anywhere,
        while a newcomer that looks as much like twins still in place as like the one removed (a variant with a
        colour detail) is not that one. Large objects get no first pass: they jitter where they stand, which
        the in-place rematch handles, and a look-alike a metre from a free one that cluster matching turned down
        is rather a replacement (the LabFront replica's armchair beside a removed chair).
        """
        factor = self.params.rematch_factor_in_use()
        if factor is None:
            return
        limit = factor * self.params.visual_threshold
        tolerance = self.params.size_tolerance_in_use()
        objects = self.map.objects

        def candidates(returning: bool) -> Callable[[int], bool]:
            return lambda i: (
                objects[i].embedding is not None and (not returning or objects[i].state == ObjectState.ABSENT)
            )

        for returning in (False, True):
            for label, rows, cols in self.leftovers(
                row_ok=lambda k: bool(self.obs.embedding_row[k] >= 0), col_ok=candidates(returning)
            ):
                if not returning and self._unmatched_cost(label) is not None:
                    continue  # large objects stay where they are: the in-place rematch is theirs
                distances = self.travel.pairwise(self.obs.positions[rows], self.map.positions[cols])
                looks = self._object_looks(rows, cols.tolist())
                ok = self._gate(distances) & (looks <= limit)
                if returning:
                    every = [i for i in self.map.objects_by_class[label] if objects[i].embedding is not None]
                    nearest = np.asarray(every)[np.argmin(self._object_looks(rows, every), axis=1)]
                    ok &= nearest[:, None] == cols[None, :]
                sizes = None
                if tolerance is not None and self.obs.extents is not None and self.map.extents is not None:
                    sizes = size_differences(self.obs.extents[rows], self.map.extents[cols])
                    ok &= sizes <= tolerance
                r, c = assign_pairs(distances, ok)
                k = self._take(rows[r], cols[c], distances[r, c])
                self.rematched.update(zip(k.tolist(), looks[r, c].tolist(), strict=True))
                if sizes is not None:
                    self.size_difference[k] = sizes[r, c]

    def _object_looks(self, rows: IntArray, cols: Sequence[int]) -> FloatArray:
        """Distances (len(rows), len(cols)) from observations ``rows`` to objects ``cols``' own embeddings."""
        return pairwise_distances(
            self.obs.embeddings[self.obs.embedding_row[rows]],
            np.stack([np.asarray(self.map.objects[i].embedding, dtype=np.float64) for i in cols]),
        )

    def _take(self, k: IntArray, i: IntArray, travel: FloatArray) -> IntArray:
        """Observations ``k`` are objects ``i``, at travel distances ``travel``; returns ``k``."""
        self.matched_object[k] = i
        self.travel_distance[k] = travel
        self.taken[i] = True
        return k

    def _assign(
        self,
        rows: IntArray,
        cols: IntArray,
        label: str,
        *,
        class_only: bool,
        allowed: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Assign observations ``rows`` to objects ``cols`` by travel distance; ``allowed`` = (row flags, column
        flags): a pair is allowed where either is set (class-only step)."""
        if rows.size * cols.size > _SPARSE_ABOVE and isinstance(self.travel, EuclideanTravel):
            self._assign_nearby(rows, cols, label, class_only=class_only, allowed=allowed)
            return
        distances = self.travel.pairwise(self.obs.positions[rows], self.map.positions[cols])
        ok = self._gate(distances)
        if allowed is not None:
            ok &= allowed[0][:, None] | allowed[1][None, :]
        if self.params.paper:
            r, c = assign_pairs(distances, ok)
        else:
            r, c = self._assign_with_cues(rows, cols, label, distances, ok)
        k = self._take(rows[r], cols[c], distances[r, c])
        self.by_class_only[k] = class_only

    def _assign_with_cues(
        self, rows: IntArray, cols: IntArray, label: str, distances: FloatArray, ok: np.ndarray
    ) -> tuple[IntArray, IntArray]:
        """react-sg's assignment: sizes must agree, and a pair must cost less than leaving both unmatched.

        With an unmatched cost u per side, the least total of matched travel plus u per Absent object and u
        per New observation equals a plain rectangular assignment on ``min(D, 2u)`` (forbidden pairs at 2u)
        from which pairs at 2u are dropped: every full assignment has the same number of pairs, so capping
        an entry at 2u is exactly the choice "match, or leave both for the dummies".
        """
        tolerance = self.params.size_tolerance_in_use()
        sizes: FloatArray | None = None
        if tolerance is not None and self.obs.extents is not None and self.map.extents is not None:
            sizes = size_differences(self.obs.extents[rows], self.map.extents[cols])
            ok = ok & (sizes <= tolerance)
        cost = self._unmatched_cost(label)
        if rows.size == 1 and cols.size == 1 and self.map.objects[int(cols[0])].state == ObjectState.ABSENT:
            # An object that had left, the only one of its kind on both sides, is back: it has no place to
            # jitter around, and no twin is there to have been removed, so it is itself wherever it returned.
            cost = None
        if cost is None:
            r, c = assign_pairs(distances, ok)
        else:
            limit = 2.0 * cost
            ok = ok & (distances < limit)
            r, c = assign_pairs(np.where(ok, distances, limit))
            keep = ok[r, c]
            r, c = r[keep], c[keep]
            self.unmatched_cost[rows] = cost
        if sizes is not None:
            self.size_difference[rows[r]] = sizes[r, c]
        left = np.ones(rows.size, dtype=bool)
        left[r] = False
        if left.any() and cols.size:
            near = np.argmin(np.where(np.isfinite(distances[left]), distances[left], np.inf), axis=1)
            picked = distances[left][np.arange(near.size), near]
            self.nearest_travel[rows[left]] = picked
            if sizes is not None:
                self.size_difference[rows[left]] = sizes[left][np.arange(near.size), near]
        return r, c

    def _assign_nearby(
        self,
        rows: IntArray,
        cols: IntArray,
        label: str,
        *,
        class_only: bool,
        allowed: tuple[np.ndarray, np.ndarray] | None,
    ) -> None:
        """``_assign`` for large problems under Euclidean travel, from candidate pairs instead of an n x m matrix.

        Candidates are the pairs within reach: within the travel gate, and under react-sg's unmatched cost
        closer than an Absent and a New together. ``assign_sparse`` then gives the dense solver's optimum
        (cardinality and total cost; equal-cost ties may differ), since every pair the dense problem could
        keep is a candidate. Without either bound every pair is allowed; assignment then runs by rings of
        reach (``nearby_assignment``): exactly the dense optimum wherever that lies inside the first ring.
        """
        axes = 2 if self.params.planar else 3
        origins = self.obs.positions[rows][:, :axes]
        targets = self.map.positions[cols][:, :axes]
        limits = [x for x in (self.params.max_travel_distance,) if x is not None]
        cost = None if self.params.paper else self._unmatched_cost(label)
        limit = None if cost is None else 2.0 * cost
        if limit is not None:
            limits.append(limit)
        tolerance = self.params.size_tolerance_in_use()
        sizes_known = tolerance is not None and self.obs.extents is not None and self.map.extents is not None
        bound = float("inf") if tolerance is None else tolerance

        def keep(r: IntArray, c: IntArray) -> np.ndarray:
            ok = np.ones(r.size, dtype=bool)
            if allowed is not None:
                ok &= allowed[0][r] | allowed[1][c]
            if sizes_known and self.obs.extents is not None and self.map.extents is not None:
                ok &= _pair_size_differences(self.obs.extents[rows[r]], self.map.extents[cols[c]]) <= bound
            return ok

        r, c, d = nearby_assignment(origins, targets, min(limits) if limits else None, keep=keep, limit=limit)
        if cost is not None:
            self.unmatched_cost[rows] = cost
        if sizes_known and self.obs.extents is not None and self.map.extents is not None:
            self.size_difference[rows[r]] = _pair_size_differences(self.obs.extents[rows[r]], self.map.extents[cols[c]])
        if not self.params.paper:
            left = np.ones(rows.size, dtype=bool)
            left[r] = False
            if left.any():
                near_d, near = cKDTree(targets).query(origins[left], k=1)
                self.nearest_travel[rows[left]] = near_d
                if sizes_known and self.obs.extents is not None and self.map.extents is not None:
                    self.size_difference[rows[left]] = _pair_size_differences(
                        self.obs.extents[rows[left]], self.map.extents[cols[near]]
                    )
        k = self._take(rows[r], cols[c], d)
        self.by_class_only[k] = class_only

    def _final_cluster(self, c: int) -> int:
        return self.merged_into.get(c, c)

    def change_set(self, groups: Sequence[IndexCluster], covered_region: CoveredRegion | None) -> ChangeSet:
        """Step 7: leftovers, cluster updates and the audited decisions."""
        gamma = self.params.visual_threshold
        observations = self.obs.observations
        objects = self.map.objects
        clusters = self.map.clusters
        group_of = np.empty(len(observations), dtype=np.intp)
        for g, group in enumerate(groups):
            group_of[list(group.members)] = g

        new_keys: dict[int, str] = {}
        for g in range(len(groups)):
            if g not in self.partner:
                new_keys[g] = f"new:{len(new_keys)}"

        # Final cluster key of every observation, and the V that put it there. Python scalars and cached
        # reason strings: this loop runs once per observation and is a visible share of a 10,000-node match.
        members_of: dict[str, list[int]] = {}
        visual_of_key: dict[str, float | None] = {}
        matched: list[Match] = []
        new: list[NewObject] = []
        decisions: list[Decision] = []
        cluster_ids = [c.id for c in clusters]
        final_id = [cluster_ids[self._final_cluster(c)] for c in range(len(clusters))]
        object_cluster = self.map.object_cluster.tolist()
        matched_object = self.matched_object.tolist()
        travel = self.travel_distance.tolist()
        class_only = self.by_class_only.tolist()
        looked = [g.embedding is not None for g in groups]
        reasons: dict[tuple[str, str], str] = {}
        sizes = _optional(self.size_difference)
        costs = _optional(self.unmatched_cost)
        nearest = _optional(self.nearest_travel)
        novelty = _optional(self.novelty)
        tolerance = self.params.size_tolerance_in_use()
        novelty_ratio = self.params.novelty_ratio_in_use()

        def reason_for(kind: str, subject: str) -> str:
            cached = reasons.get((kind, subject))
            if cached is None:
                cached = {
                    "cluster": f"minimum total travel distance inside map cluster {subject} (V <= γ={gamma:g})",
                    "class": "class and travel distance only (no embedding to compare)",
                    "joins": f"no free object of map cluster {subject} within reach; joins it",
                    "fresh": f"no map cluster of class {subject!r} within γ={gamma:g}",
                    "fresh-size": f"map clusters of class {subject!r} within γ={gamma:g} differ in size",
                    "joins-cost": f"joins map cluster {subject}: its nearest object is farther than an Absent "
                    "and a New together cost",
                    "joins-size": f"joins map cluster {subject}: its nearest object differs in size",
                    "in-place": f"stands where an object of map cluster {subject} stood and looks like it within "
                    f"{self.params.in_place_factor:g} γ"
                    + (
                        ""
                        if self.params.in_place_size_tolerance is None
                        else f", its box within {self.params.in_place_size_tolerance:.0%} of that object's"
                    ),
                    "rematch": f"left over by its cluster, looks like this object of map cluster {subject} within "
                    f"{self.params.rematch_factor or 0:g} γ: least total travel among such pairs",
                    "variant": f"its views stand out from its session cluster's (a variant of class {subject!r})",
                }[kind]
                reasons[(kind, subject)] = cached
            return cached

        for k, g in enumerate(group_of.tolist()):
            observation = observations[k]
            partner = self.partner.get(g)
            v = partner[1] if partner is not None and looked[g] else None
            i = matched_object[k]
            if i >= 0:
                key = final_id[object_cluster[i]]
                distance = travel[k]
                visual = None if class_only[k] else v
                object_id = objects[i].id
                if k in self.in_place:
                    visual = self.in_place[k]
                    reason = reason_for("in-place", key)
                elif k in self.rematched:
                    visual = self.rematched[k]
                    reason = reason_for("rematch", key)
                else:
                    reason = reason_for("class", "") if class_only[k] else reason_for("cluster", key)
                matched.append(Match(observation.id, object_id, distance, visual))
                decisions.append(
                    Decision(
                        DecisionKind.MATCHED,
                        observation.id,
                        object_id,
                        visual,
                        distance,
                        distance,
                        reason,
                        size_difference=sizes[k],
                        unmatched_cost=costs[k],
                        novelty=novelty[k],
                    )
                )
            else:
                near, cost, size = nearest[k], costs[k], sizes[k]
                if partner is not None:
                    key = final_id[partner[0]]
                    if cost is not None and near is not None and near >= 2.0 * cost:
                        reason = reason_for("joins-cost", key)
                    elif tolerance is not None and size is not None and size > tolerance:
                        reason = reason_for("joins-size", key)
                    else:
                        reason = reason_for("joins", key)
                else:
                    key = new_keys[g]
                    kind = "fresh-size" if g in self.size_blocked else "fresh"
                    if novelty_ratio is not None and (novelty[k] or 0.0) > novelty_ratio:
                        kind = "variant"
                    reason = reason_for(kind, observation.semantic_label)
                    v = None
                new.append(NewObject(observation.id, key))
                decisions.append(
                    Decision(
                        DecisionKind.NEW,
                        observation.id,
                        None,
                        v,
                        None,
                        None,
                        reason,
                        size_difference=size,
                        unmatched_cost=cost,
                        nearest_travel_distance=near,
                        novelty=novelty[k],
                    )
                )
            members_of.setdefault(key, []).append(k)
            if v is not None and not class_only[k]:
                visual_of_key.setdefault(key, v)

        # Merge targets get an update even without members: the absorbed cluster's embedding folds into them.
        for target in set(self.merged_into.values()):
            members_of.setdefault(clusters[target].id, [])
        updates = self._cluster_updates(groups, members_of, visual_of_key, new_keys)

        absent, unobserved = self._leftover_objects(covered_region, decisions)
        merges = tuple(sorted((clusters[a].id, clusters[b].id) for a, b in self.merged_into.items()))
        return ChangeSet(
            matched=tuple(matched),
            absent=absent,
            new=tuple(new),
            unobserved=unobserved,
            clusters=updates,
            visual_threshold=float(gamma),
            cluster_merges=merges,
            decisions=tuple(decisions),
            max_travel_distance=self.params.max_travel_distance,
        )

    def _cluster_updates(
        self,
        groups: Sequence[IndexCluster],
        members_of: dict[str, list[int]],
        visual_of_key: dict[str, float | None],
        new_keys: dict[int, str],
    ) -> tuple[ClusterUpdate, ...]:
        """One update per cluster that received observations (or absorbed another cluster).

        Each embedding is the view-weighted mean of the old cluster embedding(s) and the new members'. All of
        them come out of two sparse-times-dense products instead of one small stack per cluster.
        """
        cluster_index = {c.id: k for k, c in enumerate(self.map.clusters)}
        absorbed: dict[int, list[int]] = {}
        for source, target in self.merged_into.items():
            absorbed.setdefault(target, []).append(source)
        label_of_new = {key: groups[g].semantic_label for g, key in new_keys.items()}
        keys = sorted(members_of)
        view_counts = self.obs.view_counts.tolist()
        embedding_row = self.obs.embedding_row.tolist()
        obs_entries: tuple[list[int], list[int], list[float]] = ([], [], [])
        map_entries: tuple[list[int], list[int], list[float]] = ([], [], [])
        totals = [0] * len(keys)
        labels: list[str] = []
        for u, key in enumerate(keys):
            if key in cluster_index:
                c = cluster_index[key]
                labels.append(self.map.clusters[c].semantic_label)
                for part in [c, *sorted(absorbed.get(c, []))]:
                    count = self.map.clusters[part].view_count
                    totals[u] += count
                    if self.map.cluster_row[part] >= 0:
                        map_entries[0].append(u)
                        map_entries[1].append(int(self.map.cluster_row[part]))
                        map_entries[2].append(float(count))
            else:
                labels.append(label_of_new[key])
            for k in members_of[key]:
                totals[u] += view_counts[k]
                if embedding_row[k] >= 0:
                    obs_entries[0].append(u)
                    obs_entries[1].append(embedding_row[k])
                    obs_entries[2].append(float(view_counts[k]))
        dim = self.obs.dim or self.map.dim or 0
        sums = np.zeros((len(keys), dim))
        weight = np.zeros(len(keys))
        for (rows, cols, values), vectors in (
            (obs_entries, self.obs.embeddings),
            (map_entries, self.map.cluster_embeddings),
        ):
            if rows:
                w = csr_matrix((values, (rows, cols)), shape=(len(keys), vectors.shape[0]))
                sums += w @ vectors
                np.add.at(weight, rows, values)
        updates: list[ClusterUpdate] = []
        for u, key in enumerate(keys):
            updates.append(
                ClusterUpdate(
                    key=key,
                    map_cluster_id=key if key in cluster_index else None,
                    semantic_label=labels[u],
                    observation_ids=tuple(self.obs.observations[k].id for k in members_of[key]),
                    embedding=sums[u] / weight[u] if weight[u] > 0 else None,
                    view_count=totals[u],
                    visual_distance=visual_of_key.get(key),
                )
            )
        return tuple(updates)

    def _leftover_objects(
        self, covered_region: CoveredRegion | None, decisions: list[Decision]
    ) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Objects no observation took: absent inside the covered region, unobserved outside it."""
        free = np.flatnonzero(~self.taken)
        if covered_region is None:
            inside = np.ones(free.size, dtype=bool)
        else:
            inside = covered_region.contains(self.map.positions[free])
        absent: list[str] = []
        unobserved: list[str] = []
        for i, seen_possible in zip(free.tolist(), inside.tolist(), strict=True):
            obj = self.map.objects[i]
            # Only changes are reported: an absent object stays absent, an unseen one outside the region
            # keeps whatever state it had.
            if seen_possible and obj.state != ObjectState.ABSENT:
                absent.append(obj.id)
                decisions.append(
                    Decision(
                        DecisionKind.ABSENT,
                        None,
                        obj.id,
                        reason="no observation matched it",
                        unmatched_cost=self._unmatched_cost(obj.semantic_label),
                    )
                )
            elif not seen_possible and obj.state == ObjectState.PRESENT:
                unobserved.append(obj.id)
                decisions.append(
                    Decision(DecisionKind.UNOBSERVED, None, obj.id, reason="outside the session's covered region")
                )
        return tuple(absent), tuple(unobserved)


#: Travel assignments with more (observations x objects) entries than this run from candidate pairs.
_SPARSE_ABOVE = 1 << 20


def _pair_size_differences(a: FloatArray, b: FloatArray) -> FloatArray:
    """``size_differences`` of row k of ``a`` (e, 6) with row k of ``b`` (e, 6) only; shape (e,)."""
    out: FloatArray = np.empty(a.shape[0])
    step = 64  # (64, 64) blocks: the diagonal is all that is kept
    for lo in range(0, a.shape[0], step):
        block = size_differences(a[lo : lo + step], b[lo : lo + step])
        out[lo : lo + step] = np.diagonal(block)
    return out


def _optional(values: FloatArray) -> list[float | None]:
    """Per-observation audit values as Python floats, None where NaN (not measured)."""
    return [None if v != v else v for v in values.tolist()]
