"""The k shortest loop-free paths of an unweighted directed graph, exactly as networkx finds them.

``networkx.shortest_simple_paths`` (Yen's algorithm over a bidirectional breadth-first search) gives the MADS
observation's candidate paths. On the rail's state graph its generic node and edge filters (nested generators
per neighbour) cost most of a level-4 observation's time the first time a start is seen. This module runs the
same algorithm step for step over plain adjacency lists: the same search order, fringe alternation and ties, so
the same paths in the same order (tested against networkx on whole maps). Only the unweighted case is needed.
One shortcut, which keeps the answer: for the last path asked for, a spur search that cannot beat the best candidate
found so far (by a lower bound from the distances to the target) is skipped; it could only have lost to it.
"""

from __future__ import annotations

import heapq
from itertools import count
from typing import Callable, Optional, Sequence


class SimplePaths:
    """Loop-free shortest paths over a fixed directed graph with one virtual target per query.

    :param successors: ``successors[v]``: the nodes ``v`` leads to, in the order networkx would hold the edges
        (their insertion order); nodes are ``0 .. len(successors) - 1``.
    """

    #: The virtual target node joined from every target state of a query.
    SINK = -2

    def __init__(self, successors: Sequence[Sequence[int]]) -> None:
        self._succ = [list(s) for s in successors]
        self._pred: list[list[int]] = [[] for _ in self._succ]
        for v, outs in enumerate(self._succ):  # edges inserted by source, so predecessors by ascending source
            for w in outs:
                self._pred[w].append(v)

    def shortest_simple_paths(
        self, source: int, targets: Sequence[int], k: int, distances: Optional[Sequence[int]] = None,
    ) -> list[list[int]]:
        """Up to ``k`` loop-free paths from ``source`` to any of ``targets``, shortest first, without the sink.

        The same as ``list(islice(nx.shortest_simple_paths(G, source, sink), k))`` with ``G`` this graph plus
        the edges ``(t, sink)`` for ``t`` in ``targets`` (in that order), each path's sink dropped.

        :param distances: per node, the edges to the nearest of ``targets`` (any value ``>= 2**31 - 1`` where none
            is reached), if the caller has them (a distance table); otherwise found by a breadth-first search.
            They must be exact (lower bounds would do): they only decide which spur searches may be skipped.
        """
        sink = self.SINK
        targets = list(dict.fromkeys(int(t) for t in targets))
        extra = {t: self._succ[t] + [sink] for t in targets}

        def succ(v: int) -> list[int]:
            return extra.get(v) or self._succ[v]

        def pred(v: int) -> list[int]:
            return targets if v == sink else self._pred[v]

        found: list[list[int]] = []
        buffer: list[tuple[int, int, list[int]]] = []
        in_buffer: set[tuple[int, ...]] = set()
        counter = count()

        def push(cost: int, path: list[int]) -> None:
            key = tuple(path)
            if key not in in_buffer:
                heapq.heappush(buffer, (cost, next(counter), path))
                in_buffer.add(key)

        first = _bidirectional(succ, pred, int(source), sink, set(), set())
        if first is None:
            return []
        push(len(first), first)
        prev: Optional[list[int]] = None
        to_sink: Optional[Callable[[int], int]] = None  # edges from a node to the sink
        if distances is not None:
            to_sink = lambda w: 0 if w == sink else distances[w] + 1  # noqa: E731
        while len(found) < k:
            if prev is not None:
                last = len(found) == k - 1
                if last and to_sink is None:
                    reached = _distances_to(pred, sink)
                    to_sink = lambda w: reached.get(w, _FAR)  # noqa: E731
                ignore_nodes: set[int] = set()
                ignore_edges: set[tuple[int, int]] = set()
                for i in range(1, len(prev)):
                    root = prev[:i]
                    for path in found:
                        if path[:i] == root:
                            ignore_edges.add((path[i - 1], path[i]))
                    if last and buffer:
                        # The last path is the buffer's least (cost, push order); a spur that cannot cost less than
                        # the best so far would lose to it, so its search is skipped: every spur runs from root[-1]
                        # over an allowed successor w, and costs at least len(root) + 2 + (edges from w to the sink).
                        v = root[-1]
                        bound = min((to_sink(w) for w in succ(v) if w not in ignore_nodes and (v, w) not in ignore_edges), default=_FAR)
                        if i + 2 + bound >= buffer[0][0]:
                            ignore_nodes.add(v)
                            continue
                    spur = _bidirectional(succ, pred, root[-1], sink, ignore_nodes, ignore_edges)
                    if spur is not None:
                        push(len(root) + len(spur), root[:-1] + spur)
                    ignore_nodes.add(root[-1])
            if not buffer:
                break
            _, _, path = heapq.heappop(buffer)
            in_buffer.remove(tuple(path))
            found.append(path)
            prev = path
        return [p[:-1] for p in found]


_FAR = 1 << 60



def _distances_to(pred, target: int) -> dict[int, int]:
    """Edges from every node that reaches ``target`` to it (breadth-first over the predecessors)."""
    dist = {target: 0}
    fringe = [target]
    d = 0
    while fringe:
        d += 1
        nxt = []
        for v in fringe:
            for w in pred(v):
                if w not in dist:
                    dist[w] = d
                    nxt.append(w)
        fringe = nxt
    return dist


def _bidirectional(succ, pred, source: int, target: int, ignore_nodes: set, ignore_edges: set) -> Optional[list[int]]:
    """networkx's ``_bidirectional_shortest_path`` with its filters inlined; None where it raises NoPath."""
    if ignore_nodes and (source in ignore_nodes or target in ignore_nodes):
        return None
    if target == source:
        return [source]
    preds = {source: None}
    succs = {target: None}
    forward, reverse = [source], [target]
    meet = None
    while forward and reverse and meet is None:
        if len(forward) <= len(reverse):
            level, forward = forward, []
            for v in level:
                for w in succ(v):
                    if w in ignore_nodes or (v, w) in ignore_edges:
                        continue
                    if w not in preds:
                        forward.append(w)
                        preds[w] = v
                    if w in succs:
                        meet = w
                        break
                if meet is not None:
                    break
        else:
            level, reverse = reverse, []
            for v in level:
                for w in pred(v):
                    if w in ignore_nodes or (w, v) in ignore_edges:
                        continue
                    if w not in succs:
                        succs[w] = v
                        reverse.append(w)
                    if w in preds:
                        meet = w
                        break
                if meet is not None:
                    break
    if meet is None:
        return None
    path = []
    w = meet
    while w is not None:
        path.append(w)
        w = succs[w]
    head = []
    w = preds[path[0]]
    while w is not None:
        head.append(w)
        w = preds[w]
    return head[::-1] + path
