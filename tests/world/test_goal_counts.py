"""Goal-condition counts (GC's numerator and denominator) per task type, on hand-made end states.

Each case pins a small layout, starts a session on it, puts the world into an end state by hand (objects
moved, marks set, skills run), then ends the episode with ``done``: the record's
``goal_conditions_met`` / ``goal_conditions_total`` must be the count the goal algebra gives
(docs/metrics.md, "Goal conditions per task type")."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from world_helpers import layout_dict, make_episode

from votabench.backends.symbolic import SymbolicBackend
from votabench.data.models import Episode
from votabench.loop.session import EpisodeSession
from votabench.runs.records import EpisodeRecord
from votabench.world.goals import condition_count
from votabench.world.state import HELD, WorldState

KITCHEN = [
    ("counter", "CounterTop", "static"),
    ("fridge", "Fridge", "static"),
    ("microwave", "Microwave", "static"),
    ("basin", "SinkBasin", "static"),
    ("table", "DiningTable", "static"),
    ("desk", "Desk", "static"),
    ("lamp", "DeskLamp", "in:desk"),
    ("apple", "Apple", "in:counter"),
    ("apple2", "Apple", "in:table"),
    ("s1", "AppleSliced", "of:apple"),
    ("bowl", "Bowl", "in:counter"),
    ("bowl2", "Bowl", "in:counter"),
    ("watch", "Watch", "in:counter"),
    ("book", "Book", "in:counter"),
]
Edit = Callable[[SymbolicBackend, WorldState, dict[str, int]], None]


def end_record(episode: Episode, edit: Edit) -> EpisodeRecord:
    """The record of ``episode`` on KITCHEN after ``edit`` made its end state, ended by ``done``."""
    d, ids = layout_dict(*KITCHEN)
    be = SymbolicBackend(observation="none", layout=d)
    session = EpisodeSession(be, episode)
    session.reset()
    state = be.state
    edit(be, state, {h: state.layout.ids.index(i) for h, i in ids.items()})
    session.step("done")
    return session.record()


def put(*pairs: tuple[str, str]) -> Edit:
    """Move each object into a receptacle."""

    def edit(be: SymbolicBackend, s: WorldState, ix: dict[str, int]) -> None:
        for what, where in pairs:
            s.loc[ix[what]] = ix[where]

    return edit


def mark(kind: str, *what: str) -> Edit:
    """Add objects to the sticky heated / cooled / cleaned set."""

    def edit(be: SymbolicBackend, s: WorldState, ix: dict[str, int]) -> None:
        for w in what:
            setattr(s, kind, getattr(s, kind) | 1 << ix[w])

    return edit


def hold(what: str) -> Edit:
    def edit(be: SymbolicBackend, s: WorldState, ix: dict[str, int]) -> None:
        s.loc[ix[what]], s.held = HELD, ix[what]

    return edit


def run(*texts: str) -> Edit:
    """Skills executed on the backend (they must succeed)."""

    def edit(be: SymbolicBackend, s: WorldState, ix: dict[str, int]) -> None:
        for t in texts:
            assert be.step(t).success, t

    return edit


def both(*edits: Edit) -> Edit:
    def edit(be: SymbolicBackend, s: WorldState, ix: dict[str, int]) -> None:
        for e in edits:
            e(be, s, ix)

    return edit


def nothing(be: SymbolicBackend, s: WorldState, ix: dict[str, int]) -> None:
    return None


def counts(rec: EpisodeRecord) -> tuple[int | None, int | None]:
    return rec.goal_conditions_met, rec.goal_conditions_total


PICK = make_episode("pick_and_place_simple", obj="Apple", parent="Fridge")
PICK_SLICED = make_episode("pick_and_place_simple", obj="Apple", parent="Fridge", sliced=True)
LIGHT = make_episode("look_at_obj_in_light", obj="Book", parent=None, toggle="DeskLamp")
STACK = make_episode("pick_and_place_with_movable_recep", obj="Watch", mrecep="Bowl", parent="DiningTable")

CASES: list[tuple[str, Episode, Edit, tuple[int, int]]] = [
    # Pick & Place: 1 condition, +1 when sliced.
    ("pick: apple still on the counter", PICK, nothing, (0, 1)),
    ("pick: apple in the fridge", PICK, put(("apple", "fridge")), (1, 1)),
    ("pick sliced: whole apple in the fridge", PICK_SLICED, put(("apple", "fridge")), (0, 2)),
    ("pick sliced: a slice on the counter", PICK_SLICED, put(("s1", "counter")), (1, 2)),
    ("pick sliced: a slice in the fridge", PICK_SLICED, put(("s1", "fridge")), (2, 2)),
    # Examine & Light: the target held, a lamp on and visible.
    ("light: nothing done", LIGHT, nothing, (0, 2)),
    ("light: book held, lamp off", LIGHT, run("find a book", "pick up the book"), (1, 2)),
    ("light: lamp on, book not held", LIGHT, run("find a desk lamp", "turn on the desk lamp"), (1, 2)),
    (
        "light: lamp on, then book fetched elsewhere (lamp out of view)",
        LIGHT,
        run("find a desk lamp", "turn on the desk lamp", "find a book", "pick up the book"),
        (1, 2),
    ),
    (
        "light: book held at the lit lamp",
        LIGHT,
        run("find a book", "pick up the book", "find a desk lamp", "turn on the desk lamp"),
        (2, 2),
    ),
    # Stack & Place: target in mrecep, mrecep in parent, one mrecep doing both.
    ("stack: nothing done", STACK, nothing, (0, 3)),
    ("stack: watch in a bowl on the counter", STACK, put(("watch", "bowl")), (1, 3)),
    ("stack: empty bowl on the table", STACK, put(("bowl", "table")), (1, 3)),
    (
        "stack: watch in one bowl, the other bowl on the table",
        STACK,
        put(("watch", "bowl"), ("bowl2", "table")),
        (2, 3),
    ),
    ("stack: watch in a bowl on the table", STACK, put(("watch", "bowl"), ("bowl", "table")), (3, 3)),
    (
        "stack: the stacked bowl held (a held bowl stands in nothing)",
        STACK,
        both(put(("watch", "bowl")), hold("bowl")),
        (1, 3),
    ),
]
# Heat, Cool and Clean & Place: the target in the parent, a target marked, the same target both.
for task, kind in (
    ("pick_heat_then_place_in_recep", "heated"),
    ("pick_cool_then_place_in_recep", "cooled"),
    ("pick_clean_then_place_in_recep", "cleaned"),
):
    ep = make_episode(task, obj="Apple", parent="DiningTable")
    ep_sliced = make_episode(task, obj="Apple", parent="DiningTable", sliced=True)
    CASES += [
        (f"{kind}: another apple already on the table", ep, nothing, (1, 3)),
        (
            f"{kind}: an apple marked, held, none on the table",
            ep,
            both(put(("apple2", "counter")), mark(kind, "apple"), hold("apple")),
            (1, 3),
        ),
        (f"{kind}: one apple marked, the other on the table", ep, mark(kind, "apple"), (2, 3)),
        (f"{kind}: the marked apple on the table", ep, mark(kind, "apple2"), (3, 3)),
        (f"{kind} sliced: nothing sliced", ep_sliced, mark(kind, "apple2"), (0, 4)),
        (
            f"{kind} sliced: a marked slice on the table",
            ep_sliced,
            both(put(("s1", "table")), mark(kind, "s1")),
            (4, 4),
        ),
        (f"{kind} sliced: an unmarked slice on the table", ep_sliced, put(("s1", "table")), (2, 4)),
    ]


@pytest.mark.parametrize(("case", "episode", "edit", "expected"), CASES, ids=[c[0] for c in CASES])
def test_condition_counts_on_a_hand_made_end_state(
    case: str, episode: Episode, edit: Edit, expected: tuple[int, int]
) -> None:
    rec = end_record(episode, edit)
    assert counts(rec) == expected
    assert rec.success == (expected[0] == expected[1])  # all met iff the goal check succeeds
    assert len(rec.goal_failures) == expected[1] - expected[0]  # the record names each unmet one
    assert condition_count(episode) == expected[1]  # the count the algebra gives without a world


def test_every_task_type_is_covered() -> None:
    from votabench.data.models import TYPE_LABELS

    covered = {c[1].task_type for c in CASES}
    assert covered == set(TYPE_LABELS) - {"pick_two_obj_and_place"}


def session_on(episode: Episode) -> tuple[EpisodeSession, dict[str, int]]:
    d, ids = layout_dict(*KITCHEN)
    be = SymbolicBackend(observation="none", layout=d)
    session = EpisodeSession(be, episode)
    session.reset()
    return session, {h: be.state.layout.ids.index(i) for h, i in ids.items()}


def test_an_episode_that_crashed_meets_none_of_its_conditions() -> None:
    session, ix = session_on(STACK)
    put(("watch", "bowl"), ("bowl", "table"))(session.backend, session.backend.state, ix)  # type: ignore[attr-defined]
    session.fail("error", "policy: boom", "policy")  # goal met, but a crash: its state is not checked
    rec = session.record()
    assert counts(rec) == (0, 3) and not rec.success


def test_a_forced_failure_still_counts_its_conditions() -> None:
    # An invalid first output ends the episode as a failure without a goal check; its conditions are
    # counted on the state as it is (here the start state, where another apple is on the table).
    session, _ = session_on(make_episode("pick_heat_then_place_in_recep", obj="Apple", parent="DiningTable"))
    session.step("wash the apple")
    rec = session.record()
    assert rec.end_reason == "first_step_invalid" and not rec.success
    assert counts(rec) == (1, 3)
