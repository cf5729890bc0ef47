"""The task registry (ptejax.sim.tasks): a task added from this file alone is made into an env, reset and stepped
against physical expectations; unknown and duplicate names are refused in one line."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import control, env, expert, scene, starts, tasks, unseen

THREE_STUD = scene.BlockShape(half=(0.045, 0.015, 0.0125), studs=3, mass=0.045)


def two_start(key, swapped, block_order="visual"):
    """A yellow 2-stud brick and a blue 3-stud one in two distinct slots of the four-block grid."""
    ks, kj, kr = jax.random.split(key, 3)
    xy = starts.slot_xy(kj, jax.random.permutation(ks, len(starts.FOUR_SLOTS))[:2])
    return jnp.array([tasks.YELLOW, tasks.BLUE]), xy, starts.yaws(kr, 2)


# What adding a task takes: one Task, registered; nothing else in the package changes.
TWO = tasks.register(tasks.Task(name="two", n_blocks=2, start=two_start, max_seconds=20.0,
                                shapes=(scene.TWO_STUD, THREE_STUD), expert={"teleop": {"speed": 0.25}}))
ALLOWED = "['four', 'single', 'two']"


def test_the_task_is_registered_with_its_settings():
    assert tasks.get("two") is TWO and tasks.names() == ["four", "single", "two"]
    assert env.TASKS["two"] == 2 and "two" in env.TASKS and sorted(env.TASKS) == ["four", "single", "two"]
    cfg = env.EnvConfig(task="two")
    assert cfg.n_blocks == 2 and cfg.state_dim == 2 * 6 + 2 and cfg.max_steps == 20 * 20
    assert cfg.geom_pairs is None and cfg.contact_points is None  # every pair, the scene's 64 contacts
    assert expert.ExpertConfig.for_task("two").speed == 0.25
    classic = expert.ExpertConfig.classic("two")
    assert classic.speed == expert.ExpertConfig().speed and classic.grasp_dwell == classic.release_dwell == 0.0
    with pytest.raises(ValueError, match=r"layout 'two': allowed \['four', 'single'\]"):  # no unseen-object starts
        unseen.layouts(jax.random.PRNGKey(0), 4, 0.0125, "two")


def test_the_shipped_tasks_keep_their_settings():
    """The numbers the single- and four-block tasks had before they moved into their files."""
    got = {n: (t.n_blocks, t.geom_pairs, t.contact_points, t.max_seconds, t.state_dim)
           for n in ("single", "four") for t in [tasks.get(n)]}
    assert got == {"single": (1, 8, 20, 15.0, 8), "four": (4, None, None, 75.0, 26)}
    four = expert.ExpertConfig.for_task("four")
    assert (four.speed, four.slow_speed, four.yaw_speed, four.dwell, four.grip_time) == (0.38, 0.15, 1.5, 0.08, 0.35)
    assert expert.ExpertConfig.classic("single").speed == 0.16 and expert.ExpertConfig.classic("four").speed == 0.3


@pytest.mark.slow  # one reset and one step compile of the two-block scene
def test_a_registered_task_is_made_reset_and_stepped(reset, env_step):
    world = env.make("two")
    assert world is env.make(env.EnvConfig(task="two"))  # the shorthand is the same cached env
    model_half = np.asarray(world.model.geom_size)[list(world.idx.block_geom)]
    np.testing.assert_allclose(model_half, [scene.TWO_STUD.half, THREE_STUD.half], atol=1e-7)  # its own blocks
    home = np.array([[0.28, -0.12, 0.20], [-0.28, -0.12, 0.20]])  # the arms' rest pose (right arm first)
    for cond in (0, 1):
        s = reset(world, jax.random.PRNGKey(cond), cond)
        for _ in range(5):
            s = env_step(world, s, s.target)  # the arms hold still
        pos = np.asarray(s.obs["state"][:12]).reshape(2, 6)[:, :3]
        assert s.obs["state"].shape == (14,) and np.asarray(s.block_color).tolist() == [0, 1]
        np.testing.assert_array_equal(np.asarray(s.obs["state"])[[5, 11]], [0.0, 1.0])  # is_blue
        np.testing.assert_allclose(pos[:, 2], 0.0125, atol=1e-3)  # resting on the table top
        slots = np.asarray(starts.FOUR_SLOTS)
        d = np.abs(pos[:, None, :2] - slots[None]).max(-1).min(-1)
        assert np.all(d <= starts.SLOT_JITTER + 1e-3) and np.linalg.norm(pos[0, :2] - pos[1, :2]) > 0.1
        assert not np.any(np.asarray(tasks.in_box(jnp.asarray(pos))))
        lin = np.asarray(s.data.qvel)[np.array(world.idx.block_dof)[:, None] + np.arange(3)]
        assert np.abs(lin).max() < 0.01  # still
        tcp, _, grip = control.split_pose(s.obs["pose"])
        np.testing.assert_allclose(np.asarray(tcp), home, atol=5e-3)
        np.testing.assert_allclose(np.asarray(grip), 0.0, atol=1e-3)
        assert bool(s.swapped) == bool(cond) and int(s.t) == 5
        assert not bool(s.done) and int(s.failure) == 0 and not np.any(np.asarray(s.sorted | s.dropped))


def one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize("ask", [lambda: tasks.get("three"), lambda: env.EnvConfig(task="three"),
                                 lambda: env.make("three"), lambda: expert.ExpertConfig.for_task("three")])
def test_an_unknown_task_is_one_line_naming_it_and_the_tasks(ask):
    with pytest.raises(ValueError) as e:
        ask()
    assert one_line(e) == f"task='three': allowed {ALLOWED}"


@pytest.mark.parametrize("name", ["two", "single"])
def test_a_duplicate_name_is_refused_and_the_first_kept(name):
    with pytest.raises(ValueError) as e:
        tasks.register(tasks.Task(name=name, n_blocks=3, start=two_start, max_seconds=1.0))
    assert one_line(e) == f"task name {name!r}: already registered; allowed a name not in {ALLOWED}"
    assert tasks.get(name).n_blocks in (1, 2)


@pytest.mark.parametrize("kw, match", [
    (dict(name=""), r"name='': allowed a non-empty identifier"),
    (dict(n_blocks=0), r"n_blocks=0: allowed an int in 1..8"),
    (dict(n_blocks=True), r"n_blocks=True: allowed"),
    (dict(shapes=(scene.TWO_STUD,)), r"shapes=.*: allowed None or a tuple of 2 scene.BlockShape"),
    (dict(max_seconds=float("nan")), r"max_seconds=nan: allowed a finite float > 0"),
    (dict(geom_pairs=0), r"geom_pairs=0: allowed None \(all\) or an int >= 1"),
    (dict(expert={"human": {}}), r"expert=\{'human': \{\}\}: allowed a dict from \('teleop', 'classic'\)"),
    (dict(start=None), r"start=None: allowed a function"),
])
def test_a_bad_task_is_refused_in_one_line(kw, match):
    with pytest.raises(ValueError, match=match) as e:
        tasks.Task(**{**dict(name="bad", n_blocks=2, start=two_start, max_seconds=1.0), **kw})
    one_line(e)
    assert "bad" not in tasks.names()
