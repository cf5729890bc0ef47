"""The environment against physical expectations, and its handling of bad input."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.util.quiet import mjx
from ptejax.sim import control, env, judge, scene, starts

HOME_STEPS = 25  # 1.25 s: enough for a dropped block to settle


def _hold(env_step, world, state, n):
    """Step with the current target (arms hold still) n times."""
    for _ in range(n):
        state = env_step(world, state, state.target)
    return state


@pytest.fixture(scope="module")
def state0(single_sys, reset):
    return reset(single_sys, jax.random.PRNGKey(0), 0)


@pytest.mark.slow
def test_reset_layout(single_sys, state0):
    pose = np.asarray(state0.obs["pose"])
    assert pose.shape == (26,) and state0.obs["state"].shape == (single_sys.cfg.state_dim,)
    pos, rot, grip = control.split_pose(state0.obs["pose"])
    for r in np.asarray(rot):
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-4)
        np.testing.assert_allclose(r[:, 2], [0, 0, -1], atol=1e-3)  # gripper points down
    np.testing.assert_allclose(np.asarray(pos)[:, 0], [0.28, -0.28], atol=1e-3)  # right arm first
    np.testing.assert_allclose(np.asarray(grip), 0.0, atol=1e-3)  # open


@pytest.mark.slow
def test_single_block_on_its_box_side(single_sys, resets):
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    for cond in (0, 1):
        states = resets(single_sys, keys, cond)
        x = np.asarray(states.obs["state"][:, 0])
        side = np.asarray(env.box_side(states.block_color[:, 0], states.swapped))
        assert np.all(np.sign(x) == np.where(side == 0, 1, -1))


@pytest.mark.slow
def test_block_dropped_into_box_succeeds_but_is_not_placed(single_sys, env_step, state0, set_blocks):
    """Dropped from 10 cm into its box (never set down by a gripper): a success, not a placement."""
    s = set_blocks(single_sys, state0, jnp.array([[scene.BOX_X, 0.0, 0.10]]), jnp.zeros(1),
                       color=jnp.array([env.YELLOW]))  # yellow -> right box (not swapped)
    s = _hold(env_step, single_sys, s, HOME_STEPS)
    assert bool(s.sorted[0]) and bool(s.success) and bool(s.done)
    assert int(s.failure) == 0 and np.isfinite(float(s.success_time))
    assert int(s.still[0]) >= 10 and not bool(s.release_ok[0])  # at rest long enough, but never let go low
    assert not bool(s.placed) and float(s.placed_time) == np.inf


@pytest.mark.slow
def test_block_in_the_other_box_is_wrong(single_sys, env_step, state0, set_blocks):
    s = set_blocks(single_sys, state0, jnp.array([[-scene.BOX_X, 0.02, 0.10]]), jnp.array([0.3]),
                       color=jnp.array([env.YELLOW]))
    s = _hold(env_step, single_sys, s, HOME_STEPS)
    assert bool(s.wrong[0]) and not bool(s.success)
    assert env.FAILURES[int(s.failure)] == "wrong_box"


@pytest.mark.slow
def test_block_pushed_off_the_table_is_dropped(single_sys, env_step, state0, set_blocks):
    s = set_blocks(single_sys, state0, jnp.array([[0.1, 0.32, 0.0126]]), jnp.zeros(1),
                       vel=jnp.array([[0.0, 1.5, 0.0]]))
    s = _hold(env_step, single_sys, s, HOME_STEPS)
    assert bool(s.dropped[0]) and bool(s.done) and not bool(s.success)
    assert env.FAILURES[int(s.failure)] == "dropped"


@pytest.mark.slow
def test_block_on_the_table_is_not_counted(single_sys, env_step, state0):
    s = _hold(env_step, single_sys, state0, 3)
    assert not bool(s.done) and not bool(s.sorted[0]) and not bool(s.dropped[0])


def test_wrong_action_shape_raises(single_sys, state0):
    with pytest.raises(ValueError, match=r"expected \(26,\).*p_r"):
        env.step(single_sys, state0, jnp.zeros(13))


@pytest.mark.slow
def test_nan_action_is_sanitised_and_flagged(single_sys, env_step, state0):
    """A NaN/inf action is replaced by the previous target: flagged, and the step is that target's (no blow-up)."""
    a = state0.target.at[3].set(jnp.nan).at[20].set(jnp.inf)
    s = env_step(single_sys, state0, a)
    held = env_step(single_sys, state0, state0.target)
    assert bool(s.bad_action) and not bool(held.bad_action)
    assert not bool(s.sim_error)  # the physics never saw the NaN (had it, it would have reverted the step)
    np.testing.assert_array_equal(np.asarray(s.target), np.asarray(held.target))  # state0's target, sanitised
    assert np.any(np.asarray(held.data.qpos) != np.asarray(state0.data.qpos))  # a held step moves, a reverted one not
    np.testing.assert_array_equal(np.asarray(s.data.qpos), np.asarray(held.data.qpos))


@pytest.mark.parametrize("kw, match", [
    (dict(home_height=float("nan")), r"home_height=nan: allowed a float in \[0.03, 0.5\]"),
    (dict(home_height=True), r"home_height=True: allowed"),
    (dict(max_seconds=float("nan")), r"max_seconds=nan: allowed None \(the task's\) or a finite float > 0"),
    (dict(max_seconds=float("inf")), r"max_seconds=inf: allowed"),
    (dict(max_seconds=-1.0), r"max_seconds=-1.0: allowed"),
    (dict(image_hw=[48, 64]), r"image_hw=\[48, 64\]: allowed None \(state only\) or a tuple \(H, W\) of ints >= 4"),
    (dict(image_hw=(48.0, 64)), r"image_hw=\(48.0, 64\): allowed"),
    (dict(ctrl_hz=float("nan")), r"ctrl_hz=nan: allowed a float in \[1, 200\]"),
    (dict(block_order="sorted"), r"block_order='sorted': allowed \('visual', 'random'\)"),
])
def test_hostile_config_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        env.EnvConfig(**kw)


@pytest.mark.parametrize("condition", [1.5, True, np.bool_(False), 4, -1, "dark", jnp.array(1.0), jnp.array([0, 1])])
def test_hostile_condition_is_refused(single_sys, condition):
    with pytest.raises(ValueError, match=r"condition=.*: allowed a name in \('basic', .*\), an int 0..3 or a \(\) int array"):
        env.reset(single_sys, jax.random.PRNGKey(0), condition)


@pytest.mark.slow
def test_traced_condition_must_be_an_int_and_is_clipped(single_sys):
    swapped = jax.jit(lambda c: env.reset(single_sys, jax.random.PRNGKey(0), c).swapped)
    assert bool(swapped(jnp.int32(1))) and bool(swapped(jnp.int32(7)))  # 7 is clipped to 3 (both)
    with pytest.raises(ValueError, match="condition=.*float32"):
        swapped(jnp.float32(1.0))
    assert not bool(swapped(jnp.int32(2)))  # lights off alone
    # a NumPy integer is a host condition (range-checked, static): traced, not run, since eager MJX takes minutes
    out = jax.eval_shape(lambda k: env.reset(single_sys, k, np.int64(2)).swapped, jax.random.PRNGKey(0))
    assert out.shape == () and out.dtype == jnp.bool_


def test_bad_config_raises():
    with pytest.raises(ValueError, match="task='three'"):
        env.EnvConfig(task="three")
    with pytest.raises(ValueError, match="ctrl_hz"):
        env.EnvConfig(ctrl_hz=30.0)
    with pytest.raises(ValueError, match="condition"):
        env.reset(env.make(env.EnvConfig()), jax.random.PRNGKey(0), condition=7)
    with pytest.raises(ValueError, match="key"):
        env.reset(env.make(env.EnvConfig()), None)
    with pytest.raises(ValueError, match=r"solver_iterations=0: allowed None .* \[1, 100\]"):
        env.EnvConfig(solver_iterations=0)
    with pytest.raises(ValueError, match="ls_iterations=2.5"):
        env.EnvConfig(ls_iterations=2.5)
    with pytest.raises(ValueError, match=r"max_geom_pairs=0: allowed 'auto' \(the task's\), None \(all pairs\) or an int >= 1"):
        env.EnvConfig(max_geom_pairs=0)
    with pytest.raises(ValueError, match=r"max_contact_points=True: allowed 'auto' \(the task's\), None \(the scene's 64\)"):
        env.EnvConfig(max_contact_points=True)
    with pytest.raises(ValueError, match=r"substep_unroll=11: allowed an int in \[1, 10\]"):
        env.EnvConfig(substep_unroll=11)


@pytest.mark.slow
@pytest.mark.e2e
def test_a_physics_blowup_is_kept_out_and_flagged(single_sys, reset, set_blocks):
    """A block thrown at 1e20 m/s makes the solver's state non-finite: the env keeps the last finite one and ends."""
    s = reset(single_sys, jax.random.PRNGKey(0), 0)
    pos, yaw = judge.block_poses(single_sys, s.data)
    s = set_blocks(single_sys, s, pos, yaw, vel=jnp.array([[1e20, 0.0, 0.0]]))
    two = jax.jit(lambda s: (lambda a: (a, env.step(single_sys, a, a.target)))(env.step(single_sys, s, s.target)))
    s1, s2 = two(s)
    for st in (s1, s2):
        assert bool(st.sim_error) and bool(st.done) and env.FAILURES[int(st.failure)] == "sim_error"
        assert bool(jnp.all(jnp.isfinite(st.data.qpos))) and bool(jnp.all(jnp.isfinite(st.data.qvel)))
        assert bool(jnp.all(jnp.isfinite(st.obs["state"]))) and not bool(st.success)
    np.testing.assert_array_equal(np.asarray(s1.data.qpos), np.asarray(s.data.qpos))  # the last finite state
    assert int(s2.t) == 2


def test_solver_iterations_reach_the_model():
    """The physics-speed knobs override the scene's solver settings; None keeps them."""
    default = env.make(env.EnvConfig()).model.opt
    fast = env.make(env.EnvConfig(solver_iterations=2, ls_iterations=4)).model.opt
    assert (default.iterations, default.ls_iterations) == (5, 3)
    assert (fast.iterations, fast.ls_iterations) == (2, 4)
    slots = lambda **kw: mjx.make_data(env.make(env.EnvConfig(**kw)).model)._impl.contact.dist.shape[0]
    assert (slots(), slots(max_contact_points=None), slots(max_geom_pairs=None, max_contact_points=None)) == (20, 32, 52)
    assert slots(task="four") == 64  # the scene's cap


@pytest.mark.slow
@pytest.mark.e2e
def test_line_search_has_converged_at_the_scene_setting(single_sys, monkeypatch):
    """Every physics step of a demonstrator episode (approach, grasp, lift, carry) gives the same
    accelerations with the scene's 3 line-search iterations as with 30: fewer is only faster."""
    from ptejax.closedloop import rollout
    assert single_sys.model.opt.ls_iterations == 3
    ref = env.make(env.EnvConfig(ls_iterations=30)).model
    worst, step = [], mjx.step
    def compared(m, d):
        out = step(m, d)
        jax.debug.callback(lambda a, b: worst.append((float(a), float(b))),
                           jnp.abs(out.qacc - step(ref, d).qacc).max(), jnp.abs(out.qacc).max())
        return out
    monkeypatch.setattr(mjx, "step", compared)  # a fresh jit below: nothing cached sees the patch
    episode = jax.jit(lambda k: rollout.expert_episode(single_sys, k, 0, 100)[0])
    final = jax.block_until_ready(episode(jax.random.PRNGKey(2)))
    diff, scale = np.array(worst).T
    assert len(diff) == 1000 and float(final.obs["state"][2]) > 0.06  # 10 substeps a step; the block is carried
    assert diff.max() <= 1e-6 * scale.max()


@pytest.mark.slow
@pytest.mark.e2e
def test_broadphase_keeps_every_touching_pair(single_sys):
    """max_geom_pairs=k collides the k pairs with the nearest bounding spheres (4 contact slots each) and
    max_contact_points=n keeps the n deepest contacts: the defaults (8 pairs, 20 points) give the same
    touching contacts as all 13 pairs and 52 points (a block in a box touches the table and a wall, 5
    spheres overlap); k=1 keeps only the table, n=4 only the 4 deepest touching points."""
    hx, _, hz = scene.TWO_STUD.half
    pos = jnp.array([[scene.BOX_X + scene.BOX_INNER_HALF - hx + 0.001, 0.0, hz - 0.001]])  # into wall and table
    def touching(world):
        s = env.reset(world, jax.random.PRNGKey(0), 0)
        c = jax.jit(lambda s: env.set_blocks(world, s, pos, jnp.zeros(1)))(s).data._impl.contact
        hit = np.asarray(c.dist) < 0
        return c.dist.shape[0], sorted(zip(np.asarray(c.geom)[hit].tolist(), np.round(np.asarray(c.dist)[hit], 6)))
    slots, every = touching(env.make(env.EnvConfig(max_geom_pairs=None, max_contact_points=None)))
    slots_default, culled = touching(single_sys)
    slots1, table_only = touching(env.make(env.EnvConfig(max_geom_pairs=1)))
    slots4, deepest = touching(env.make(env.EnvConfig(max_contact_points=4)))
    assert (slots, slots_default, slots1, slots4) == (52, 20, 4, 4)
    assert env.EnvConfig(task="four").geom_pairs is None and env.EnvConfig(task="four").contact_points is None
    wall = scene.build(1).geom("box_r_w0").id
    geoms = lambda cs: {g for pair, _ in cs for g in pair}
    assert len(every) > 4 and wall in geoms(every) and culled == every  # the table's 4 and the wall's
    assert len(table_only) == 4 and wall not in geoms(table_only) and all(c in every for c in table_only)
    assert len(deepest) == 4 < len(every) and all(c in every for c in deepest)


@pytest.mark.slow
@pytest.mark.e2e
def test_random_actions_never_nan(single_sys):
    """Random in-range poses (random rotations and grips) for a small batch: the physics never blows up.

    env.physics reverts a non-finite step, so the state is finite by construction: the test reads
    sim_error, which a reverted step sets, and checks the arms moved (a reverted step moves nothing).
    """
    B, T = 4, 30

    @jax.jit
    def run(keys):
        states = jax.vmap(lambda k: env.reset(single_sys, k, 0))(keys)
        def body(s, k):
            a = jax.vmap(control.random_action)(jax.random.split(k, B))
            s = jax.vmap(lambda s, a: env.step(single_sys, s, a))(s, a)
            return s, s.sim_error
        return states, jax.lax.scan(body, states, jax.random.split(keys[0], T))
    s0, (s, sim_error) = run(jax.random.split(jax.random.PRNGKey(5), B))
    assert not bool(sim_error.any()) and not bool(s.bad_action.any())
    assert np.asarray(s.t).tolist() == [T] * B
    moved = np.abs(np.asarray(s.data.qpos) - np.asarray(s0.data.qpos)).max(axis=1)  # (B,) largest joint change
    assert (moved > 1e-2).all(), moved


@pytest.fixture(scope="module")
def demo(single_sys):
    """One default (teleoperator-like) demonstrator episode, 220 steps: (final state, records)."""
    from ptejax.closedloop import rollout
    return rollout.expert_episodes(single_sys, jax.random.split(jax.random.PRNGKey(2), 1), jnp.zeros(1, jnp.int32), 220)


@pytest.mark.slow
def test_grasped_block_does_not_slip_during_carry(single_sys, demo):
    """Expert episode: while the block is lifted, its offset from the TCP stays put (no slip)."""
    final, recs = demo
    block = np.asarray(recs["obs"]["state"][0, :, :3])  # (T, 3)
    pose = np.asarray(recs["obs"]["pose"][0])
    side = int(np.asarray(env.box_side(final.block_color[0, 0], final.swapped[0])))
    tcp, grip = pose[:, 13 * side:13 * side + 3], pose[:, 13 * side + 12]
    carried = (block[:, 2] > 0.06) & (grip > 0.3)
    assert carried.sum() >= 20, "the expert never carried the block"
    offset = block[carried] - tcp[carried]
    assert np.abs(offset - np.median(offset, axis=0)).max() < 0.005  # < 5 mm of slip over the carry


@pytest.mark.slow
def test_demonstrator_places_the_block(single_sys, demo):
    """The demonstrator sets the block down and lets go: placed, a little after success (the still dwell)."""
    final, recs = demo
    assert bool(final.success[0]) and bool(final.placed[0])
    lag = float(final.placed_time[0] - final.success_time[0])
    assert single_sys.cfg.rules.place_dwell_s - 0.05 <= lag < 1.0, lag
    assert float(final.placed_time[0]) < float(recs["plan_steps"][0]) * single_sys.cfg.ctrl_dt  # before the plan ends


@pytest.mark.slow
def test_four_blocks_are_numbered_in_visual_order(four_sys, resets):
    """Visual numbering: the same blocks as the random numbering, renumbered by starts.visual_key ascending."""
    keys = jax.random.split(jax.random.PRNGKey(3), 16)
    shuffled = env.make(env.EnvConfig(task="four", block_order="random"))
    blocks = lambda s: np.asarray(s.obs["state"])[:, :24].reshape(16, 4, env.BLOCK_FEATURES)
    vis, rnd = blocks(resets(four_sys, keys, 0)), blocks(resets(shuffled, keys, 0))
    key = lambda b: starts.visual_key(b[..., 5], b[..., 0], b[..., 1])  # (16, 4)
    assert np.all(np.diff(key(vis), axis=1) > 0)  # ascending
    assert np.mean(np.any(np.diff(key(rnd), axis=1) < 0, axis=1)) > 0.5  # random numbering is mostly out of order
    for v, r in zip(vis, rnd):  # the same four blocks (position, yaw, colour), only renumbered
        np.testing.assert_allclose(v, r[np.argsort(key(r[None])[0])], atol=1e-5)
    assert np.all(vis[:, :2, 5] == 0) and np.all(vis[:, 2:, 5] == 1)  # yellow first


@pytest.mark.slow
def test_set_arms_poses_the_tcp_as_mujoco_does(single_sys, state0):
    """Arms posed off home by env.set_arms: the observed tcp pose is MuJoCo's (C) forward kinematics of the same
    joint angles, the block does not move, and the references follow."""
    import mujoco
    q = state0.q_ref + jnp.array([[0.3, -0.2, 0.25, 0.1, -0.3, 0.2], [-0.25, 0.2, -0.1, 0.3, 0.2, -0.2]])
    posed = jax.jit(env.set_arms)(single_sys, state0, q)
    m = scene.build(1)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(posed.data.qpos)
    mujoco.mj_forward(m, d)
    pose = np.asarray(posed.obs["pose"]).reshape(2, 13)
    for a, site in enumerate(single_sys.idx.tcp_site):
        np.testing.assert_allclose(pose[a, :3], d.site_xpos[site], atol=1e-4)
    moved = np.linalg.norm(pose[:, :3] - np.asarray(state0.obs["pose"]).reshape(2, 13)[:, :3], axis=1)
    assert (moved > 0.05).all(), moved  # the constructed pose is not home's
    np.testing.assert_allclose(np.asarray(posed.obs["state"]), np.asarray(state0.obs["state"]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(posed.q_ref), np.asarray(q))
