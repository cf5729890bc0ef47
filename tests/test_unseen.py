"""Unseen objects (ptejax.sim.unseen): the scenes, the colour bookkeeping and the box a
released object lands in, against physical expectations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import env, scene, starts, tasks
from ptejax.closedloop import rollout_metrics
from ptejax.sim import unseen as unseen
CFG = env.EnvConfig(task="single")


@pytest.mark.parametrize("name", list(unseen.OBJECTS))
def test_object_scene_has_the_object_in_its_colour(name):
    shape, colour, _ = unseen.OBJECTS[name]
    sys_ = unseen.object_sys(CFG, shape, colour)
    model = unseen.object_model(shape)
    body = model.geom_bodyid[sys_.idx.block_geom[0]]
    parts = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
    assert len(parts) == 1 + shape.studs  # the brick and its studs
    np.testing.assert_allclose(np.asarray(sys_.rgba)[parts], np.tile(scene.COLORS[colour], (len(parts), 1)))
    np.testing.assert_allclose(model.geom_size[sys_.idx.block_geom[0]], shape.half, atol=1e-9)
    sink = model.geom("colour_sink").id  # the env's yellow/blue painting goes to a hidden geom instead
    assert sys_.idx.block_parts == ((sink,),) and model.geom_pos[sink][2] < -1.0


def test_box_colour_follows_the_layout():
    box = np.array([0, 1, -1, 0, 1, -1])
    swapped = np.array([False, False, False, True, True, True])
    assert unseen.box_colour(box, swapped).tolist() == ["yellow", "blue", "none", "blue", "yellow", "none"]


def test_starts_are_on_the_table_centre_not_over_a_box():
    half_z = unseen.OBJECTS["blue_4stud"][0].half[2]
    pos, yaw = unseen.layouts(jax.random.PRNGKey(0), 64, half_z)
    pos, yaw = np.asarray(pos), np.asarray(yaw)
    assert pos.shape == (64, 1, 3) and yaw.shape == (64, 1)
    assert np.all(np.abs(pos[..., 0]) < 0.23) and np.all(np.abs(pos[..., 1]) < 0.1)
    np.testing.assert_allclose(pos[..., 2], half_z + 1e-4)
    assert not np.any(np.asarray(jax.vmap(lambda p: tasks.in_box(p, 0.0))(pos)))


def test_single_layout_starts_where_a_single_block_does_on_either_side():
    half_z = unseen.OBJECTS["purple_2stud"][0].half[2]
    pos, _ = unseen.layouts(jax.random.PRNGKey(1), 256, half_z, "single")
    x, y = np.asarray(pos)[:, 0, 0], np.asarray(pos)[:, 0, 1]
    assert np.all((np.abs(x) >= starts.SINGLE_X[0]) & (np.abs(x) <= starts.SINGLE_X[1]))
    assert np.all((y >= starts.SINGLE_Y[0]) & (y <= starts.SINGLE_Y[1]))
    assert 0.4 < np.mean(x > 0) < 0.6  # the side says nothing of the colour
    with pytest.raises(ValueError, match="'ring'"):
        unseen.layouts(jax.random.PRNGKey(1), 4, half_z, "ring")


def test_near_box_is_the_box_on_the_objects_side():
    box, x = np.array([0, 0, 1, 1, -1, -1]), np.array([0.2, -0.2, 0.2, -0.2, 0.2, -0.2])
    assert unseen.near_box(box, x).tolist() == [True, False, False, True, False, False]


@pytest.mark.slow
@pytest.mark.e2e
def test_released_unseen_object_lands_in_the_box_below():
    """A green 3-stud dropped over the left box ends there: 'blue' in the basic layout, 'yellow' swapped."""
    shape, colour, _ = unseen.OBJECTS["green_3stud"]
    sys_ = unseen.object_sys(CFG, shape, colour)

    @jax.jit
    def drop(key, condition):
        s = env.reset(sys_, key, condition)
        s = env.set_blocks(sys_, s, jnp.array([[-scene.BOX_X, 0.01, 0.10]]), jnp.array([0.4]))
        s = jax.lax.fori_loop(0, 25, lambda _, s: env.step(sys_, s, s.target), s)  # 1.25 s to settle
        return rollout_metrics.final_box(s), s.swapped, s.dropped

    for condition, want in ((0, "blue"), (1, "yellow")):
        box, swapped, dropped = drop(jax.random.PRNGKey(condition), condition)
        assert not bool(dropped[0]) and int(box[0]) == 1
        assert unseen.box_colour(np.asarray(box), np.asarray(swapped)).tolist() == [want]


def test_among_bricks_balances_the_bricks_and_leaves_block_0_the_missing_colour():
    """Four distinct jittered slots, the object's a random one; bricks 2 yellow + 1 blue, then 1 + 2, by fours."""
    pos, yaw, colour = (np.asarray(a) for a in unseen.among_bricks(jax.random.PRNGKey(3), 64, 0.0125))
    assert pos.shape == (64, 4, 3) and yaw.shape == (64, 4) and colour.shape == (64, 4)
    sep = np.linalg.norm(pos[:, :, None, :2] - pos[:, None, :, :2], axis=-1) + np.eye(4)
    assert sep.min() > 0.1  # slots 0.135 m apart at least, jittered by 0.015 m each
    assert 0.3 < np.mean(pos[:, 0, 0] > 0) < 0.7  # the object's side says nothing
    blue = colour == tasks.BLUE
    assert np.all(blue.sum(1) == 2)  # with block 0's colour, two of each: the counts a four-block policy sorts
    bricks_blue = blue[:, 1:].sum(1)
    assert bricks_blue[:4].tolist() == [1] * 4 and bricks_blue[4:8].tolist() == [2] * 4 and np.mean(bricks_blue == 1) == 0.5


def test_four_block_object_scene_paints_the_bricks_not_the_object():
    shape, colour, _ = unseen.OBJECTS["blue_4stud"]
    cfg = env.EnvConfig(task="four")
    sys_, base = unseen.object_sys(cfg, shape, colour), env.make(cfg)
    model = unseen.object_model(shape, 4)
    assert len(sys_.idx.block_geom) == 4
    for i in (1, 2, 3):  # each brick's box and two studs, painted by the env
        body = model.geom_bodyid[sys_.idx.block_geom[i]]
        assert sorted(sys_.idx.block_parts[i]) == [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
        assert len(sys_.idx.block_parts[i]) == 3
    assert sys_.idx.block_parts[0] == (model.geom("colour_sink").id,)
    np.testing.assert_allclose(model.geom_size[sys_.idx.block_geom[0]], shape.half, atol=1e-9)
    np.testing.assert_allclose(model.geom_size[sys_.idx.block_geom[1]], scene.TWO_STUD.half, atol=1e-9)
    assert sys_.model.opt.iterations == base.model.opt.iterations
