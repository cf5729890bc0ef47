"""The task's rules (ptejax.sim.tasks) on constructed poses, against NumPy brute force and hand-made histories."""
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import env, scene, tasks
from ptejax.sim.tasks import FAILURE

RULES = tasks.Rules()
HALF_Z = scene.TWO_STUD.half[2]
X = scene.BOX_X


def test_failure_names_keep_the_table_order():
    assert tasks.FAILURES == env.FAILURES == ("none", "dropped", "wrong_box", "timeout", "sim_error")
    assert [int(f) for f in FAILURE] == list(range(5)) and FAILURE.timeout == 3


def test_in_box_and_held_against_numpy():
    rng = np.random.default_rng(0)
    pos = rng.uniform([-0.65, -0.15, 0.0], [0.65, 0.15, 0.1], size=(500, 3)).astype(np.float32)
    tcp = rng.uniform(-0.02, 0.02, size=(2, 3)).astype(np.float32) + pos[:2]  # each arm at a block
    grip = np.array([0.9, 0.2], np.float32)
    for margin in (0.0, 0.01):
        half = scene.BOX_INNER_HALF + margin
        want = np.stack([(abs(pos[:, 0] - s * X) < half) & (abs(pos[:, 1]) < half) for s in (1, -1)], 1)
        np.testing.assert_array_equal(np.asarray(tasks.in_box(jnp.asarray(pos), margin)), want)
    dist = np.linalg.norm(pos[:, None] - tcp[None], axis=-1)
    want = (dist < RULES.hold_dist) & (grip > RULES.hold_grip)[None]
    got = np.asarray(tasks.held_by(RULES, jnp.asarray(pos), jnp.asarray(tcp), jnp.asarray(grip)))
    np.testing.assert_array_equal(got, want)
    assert want[:, 0].any() and not got[:, 1].any()  # arm 0's closed gripper holds some; arm 1's open one none


def test_block_status_and_outcome():
    """Yellow goes right unless swapped; a held or moving block is not sorted; off the table is dropped."""
    pos = jnp.array([[X, 0.0, HALF_Z], [-X, 0.0, HALF_Z], [X, 0.0, HALF_Z], [0.0, 0.40, HALF_Z]])
    lin = jnp.zeros((4, 3)).at[2, 0].set(0.1)
    held = jnp.array([False, False, False, False])
    color = jnp.array([tasks.YELLOW, tasks.YELLOW, tasks.YELLOW, tasks.BLUE])
    for swapped, want_sorted, want_wrong in ((False, [1, 0, 0, 0], [0, 1, 0, 0]), (True, [0, 1, 0, 0], [1, 0, 0, 0])):
        srt, wrong, dropped = tasks.block_status(RULES, pos, lin, held, color, jnp.array(swapped))
        assert np.asarray(srt).tolist() == [bool(v) for v in want_sorted]
        assert np.asarray(wrong).tolist() == [bool(v) for v in want_wrong]
        assert np.asarray(dropped).tolist() == [False, False, False, True]
    srt, _, _ = tasks.block_status(RULES, pos, lin, held.at[0].set(True), color, jnp.array(False))
    assert not bool(srt[0])  # held: not sorted
    t, f = jnp.array(True), jnp.array(False)
    code = lambda *a: FAILURE(int(tasks.outcome(*a)[2]))
    all_sorted, none_ = jnp.ones(2, bool), jnp.zeros(2, bool)
    assert [bool(v) for v in tasks.outcome(all_sorted, none_, none_, f, f)[:2]] == [True, True]
    assert code(all_sorted, none_, none_, f, f) is FAILURE.none
    assert code(none_, none_, none_, f, f) is FAILURE.none and not bool(tasks.outcome(none_, none_, none_, f, f)[1])
    assert code(none_, none_, none_, t, f) is FAILURE.timeout
    assert code(none_, jnp.array([True, False]), none_, t, f) is FAILURE.wrong_box
    assert code(none_, jnp.array([True, False]), jnp.array([False, True]), t, f) is FAILURE.dropped
    assert code(none_, none_, jnp.array([False, True]), t, t) is FAILURE.sim_error


def _history(zs, held, x=X, spin=0.0, dt=0.05):
    """Run tasks.placement over a history of one yellow block's heights and held flags: placed-now per step."""
    ok, still, out = jnp.zeros(1, bool), jnp.zeros(1, jnp.int32), []
    prev = zs[0]
    xs = np.broadcast_to(x, (len(zs),))
    for z, h, xx in zip(zs, held, xs):
        pos = jnp.array([[xx, 0.0, z]])
        lin = jnp.array([[0.0, 0.0, (z - prev) / dt]])
        ang = jnp.array([[0.0, 0.0, spin]])
        ok, still, now = tasks.placement(RULES, dt, ok, still, pos, lin, ang, jnp.array([HALF_Z]), jnp.array([h]),
                                         jnp.array([tasks.YELLOW]), jnp.array(False))
        out.append(bool(now[0]))
        prev = z
    return out


def test_placed_needs_a_low_release_in_the_box_and_a_still_dwell():
    """Set down 3 mm above the floor and let go: placed after 0.25 s (5 steps) of stillness, not before;
    let go 10 cm up (it falls and lands): never; never held (knocked in), or let go over the other box: never."""
    floor = HALF_Z
    set_down = [floor + 0.05] * 3 + [floor + 0.003] * 3 + [floor] * 8
    held = [True] * 6 + [False] * 8
    got = _history(set_down, held)
    # step 6 still moves (it slid the 3 mm down); steps 7.. are still, and the 5th (0.25 s) places it
    assert got == [False] * 11 + [True] * 3
    calm = _history([floor] * 12, [True] * 6 + [False] * 6)  # held still on the floor, let go without a jolt
    assert calm == [False] * 10 + [True] * 2  # the dwell counts from the release, not while held
    dropped = [floor + 0.10] * 6 + [floor + 0.09, floor + 0.05, floor] + [floor] * 10
    assert not any(_history(dropped, [True] * 6 + [False] * 13))
    assert not any(_history([floor] * 14, [False] * 14))
    assert not any(_history(set_down, held, x=-X))  # a yellow block set down in the left (blue) box
    assert not any(_history(set_down, held, spin=1.0))  # still spinning


def test_placed_is_lost_when_the_block_leaves_its_box():
    floor = HALF_Z
    zs = [floor + 0.003] * 3 + [floor] * 14
    held = [True] * 3 + [False] * 14
    xs = np.array([X] * 9 + [X + 0.2] * 2 + [X] * 6)  # placed, then knocked out for 2 steps, back in the box
    got = _history(zs, held, x=xs)
    assert got[:9] == [False] * 8 + [True] and not any(got[9:])


@pytest.mark.parametrize("field, value", [("hold_dist", 0.0), ("place_height", float("nan")),
                                          ("place_dwell_s", float("inf")), ("fall_z", 0.01), ("still_spin", True)])
def test_bad_rules_raise(field, value):
    with pytest.raises(ValueError, match=f"Rules.{field}="):
        tasks.Rules(**{field: value})
