"""The look-once tracker (ptejax/policies/track.py) on constructed grasps: what a block is read as, step by step."""
import numpy as np
import jax.numpy as jnp
import pytest

from ptejax.sim import control
from ptejax.policies import track

CFG = track.TrackConfig()
REST = 0.012


def reading(blocks, flags=(1.0, 0.0)) -> np.ndarray:
    """The estimator's reading (S,) of blocks at (x, y, z) with yaw 0, yellow."""
    b = np.zeros((len(blocks), 6), np.float32)
    b[:, :3], b[:, 3] = blocks, 1.0
    return np.concatenate([b.ravel(), np.asarray(flags, np.float32)])


def pose(tcp0, grip0, yaw0=0.0, tcp1=(1.0, 1.0, 0.3), grip1=0.0):
    """The arms' pose (26,): arm 0 at tcp0, turned by yaw0 about z, closed to grip0; arm 1 elsewhere."""
    c, s = np.cos(yaw0), np.sin(yaw0)
    rot = np.stack([np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), np.eye(3)])
    return control.join_pose(jnp.array([tcp0, tcp1], jnp.float32), jnp.array(rot, jnp.float32),
                             jnp.array([grip0, grip1], jnp.float32))


def blocks_of(state) -> np.ndarray:
    return np.asarray(state)[:24].reshape(4, 6)


START = [[0.1 * i, 0.0, REST] for i in range(4)]


def run(poses, first=None, later=None):
    """Update a fresh track with `first` then `later` readings, one per pose: the states read."""
    t, out = track.init(4, 6, 26), []
    first = reading(START) if first is None else first
    later = first + 0.3 if later is None else later  # every reading after the first is ignored
    for i, p in enumerate(poses):
        t, s = track.update(CFG, t, first if i == 0 else later, p)
        out.append(s)
    return t, out


def test_grasp_carry_and_release():
    """A block taken by the closing gripper is read in it (offset kept, yaw turned with the TCP), then set down
    under the release point at its rest height; the others stay where they were first read."""
    t, (s0, s1, s2, s3) = run([pose([0.2, 0.0, 0.3], 0.0), pose([0.205, 0.0, 0.006], 0.55),
                               pose([0.3, 0.1, 0.2], 0.55, np.pi / 4), pose([0.3, 0.1, 0.05], 0.1, np.pi / 4)])
    np.testing.assert_allclose(blocks_of(s0)[:, :3], START, atol=1e-6)
    np.testing.assert_allclose(blocks_of(s1)[2, :3], [0.2, 0.0, REST], atol=1e-6)  # taken, not yet moved
    np.testing.assert_allclose(blocks_of(s2)[2, :5], [0.295, 0.1, 0.206, 0.0, 1.0], atol=1e-6)  # 2 yaw: 90 deg
    np.testing.assert_allclose(blocks_of(s3)[2, :5], [0.295, 0.1, REST, 0.0, 1.0], atol=1e-6)
    assert np.asarray(t.holder).tolist() == [-1, -1, -1, -1]
    for s in (s1, s2, s3):
        np.testing.assert_allclose(np.delete(blocks_of(s), 2, axis=0), np.delete(blocks_of(s0), 2, axis=0))
        np.testing.assert_allclose(np.asarray(s)[24:], [1.0, 0.0])  # the flags as first read


def test_closing_on_nothing_or_far_away_takes_no_block():
    """Fingers shut (closure 1: nothing between them) put a briefly taken block back where it was; a gripper
    closing more than `radius` from every block takes none."""
    _, (_, s1, s2, s3) = run([pose([0.2, 0.0, 0.3], 0.0), pose([0.2, 0.0, 0.006], 0.5), pose([0.2, 0.0, 0.006], 1.0),
                              pose([0.2, 0.0, 0.2], 1.0)])
    np.testing.assert_allclose(blocks_of(s3)[:, :3], START, atol=1e-6)
    t, (*_, s) = run([pose([0.25, 0.0, 0.006], 0.0), pose([0.25, 0.0, 0.006], 0.55), pose([0.25, 0.0, 0.2], 0.55)])
    assert np.asarray(t.holder).tolist() == [-1] * 4
    np.testing.assert_allclose(blocks_of(s)[:, :3], START, atol=1e-6)


def test_two_grippers_take_one_block_each():
    """Both arms closing at once near two blocks take the block nearest each; a holding gripper takes no other."""
    t, out = run([pose([0.0, 0.0, 0.3], 0.0), pose([0.01, 0.0, 0.006], 0.55, tcp1=(0.3, 0.01, 0.006), grip1=0.55),
                  pose([0.1, 0.0, 0.006], 0.55, tcp1=(0.5, 0.5, 0.2), grip1=0.55)])
    assert np.asarray(t.holder).tolist() == [0, -1, -1, 1]
    np.testing.assert_allclose(blocks_of(out[-1])[[0, 3], :3], [[0.09, 0.0, REST], [0.5, 0.49, 0.206]], atol=1e-6)
    np.testing.assert_allclose(blocks_of(out[-1])[1, :3], START[1], atol=1e-6)  # passed over, not taken


def test_track_config_refuses_what_cannot_track():
    with pytest.raises(ValueError, match="grip_lo=0.9, grip_hi=0.5: expected 0 <= grip_lo < grip_hi <= 1"):
        track.TrackConfig(grip_lo=0.9, grip_hi=0.5)
    with pytest.raises(ValueError, match="radius=nan: expected a finite distance > 0"):
        track.TrackConfig(radius=float("nan"))


def test_a_lost_block_is_read_again_once_the_arms_are_clear():
    """With reread > 0, a block whose grasp shut on nothing is read from the estimator again, but only at a step
    every TCP is farther than reread from it; with reread = 0 (the default) it stays where it was set down."""
    moved = reading([[0.25, 0.05, REST]] + START[1:])  # the estimator now sees block 0 pushed
    poses = [pose([0.0, 0.0, 0.3], 0.0), pose([0.0, 0.0, 0.006], 0.5), pose([0.0, 0.0, 0.006], 1.0),
             pose([0.1, 0.0, 0.1], 1.0), pose([0.6, 0.4, 0.3], 0.0)]
    cfg = track.TrackConfig(reread=0.15)
    t, out = track.init(4, 6, 26), []
    for i, p in enumerate(poses):
        t, s = track.update(cfg, t, reading(START) if i == 0 else moved, p)
        out.append(blocks_of(s)[0, :3])
    np.testing.assert_allclose(out[3], START[0], atol=1e-6)  # lost, but the arm is 0.1 m away: not yet
    np.testing.assert_allclose(out[4], [0.25, 0.05, REST], atol=1e-6)  # the arm clear: read again
    assert not bool(np.asarray(t.lost).any())
    _, plain = run(poses, later=moved)
    np.testing.assert_allclose(blocks_of(plain[-1])[0, :3], START[0], atol=1e-6)
