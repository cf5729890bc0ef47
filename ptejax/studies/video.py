"""MP4s of one episode: the three stereo pairs tiled with an overview camera, time and status on top.

One code path for every video. A *step* is a hashable callable `step(world, aux, carry) -> (carry,
state)` for one control step: `ExpertStep` (open-loop scripted plan, carry = env state) or
`PolicyStep` (the f-sweep's own closed-loop step, rollout.step: ACT -> PTE ensembler ->
physics). `write` runs the step in jitted `lax.scan` chunks, each returning the frames of its steps
(rendered by ptejax.sim.render after every step), and writes them as they come so memory stays
bounded. Frame layout (each cell H x 2W, `res` per eye):
    overview camera      | head pair (left | right eye)
    left wrist pair      | right wrist pair
    status bar: time, task, condition, who acts (expert / PTE f=..), blocks sorted / wrong / dropped, outcome
The video plays in real time by default and stops `tail_s` seconds after the episode is done, or
after `steps` control steps. It is written under a temporary name and renamed when complete.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ptejax.sim import env, expert, render
from ptejax.pte import executor
from ptejax.policies import act_policy, base, saved
from ptejax.closedloop import rollout, sweep

STATUS_KEYS = ("t", "sorted", "wrong", "dropped", "success", "done", "failure", "success_time",
               "placed", "placed_time")


@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """How a video looks and how it is produced (static)."""

    res: tuple[int, int] = (120, 160)  # (H, W) of one eye
    chunk: int = 50  # control steps per jitted scan
    tail_s: float = 1.0  # seconds shown after the episode is done
    overview_fovy: float = 28.0  # overview camera fovy (deg): the 2:1 cell shows the table
    fps: float | None = None  # None: the control rate (real time)

    def __post_init__(self):
        h, w = self.res
        if h < 8 or w < 8 or h % 2 or w % 2:
            raise ValueError(f"res={self.res}: expected even (H, W), each >= 8")
        if self.chunk < 1 or self.tail_s < 0:
            raise ValueError(f"chunk={self.chunk}, tail_s={self.tail_s}: need chunk >= 1, tail_s >= 0")

    @property
    def rcfg(self) -> render.RenderConfig:
        """Per-eye render settings."""
        return render.RenderConfig(height=self.res[0], width=self.res[1])


class Written(NamedTuple):
    """What `write` produced."""

    path: Path
    frames: int
    fps: float
    size: tuple[int, int]  # (width, height) of a frame
    status: dict  # status of the last frame written


def parse_res(text: str) -> tuple[int, int]:
    """'320x240' (width x height, per eye) -> (height, width)."""
    w, h = (int(v) for v in text.lower().split("x"))
    return VideoConfig(res=(h, w)).res


# ----------------------------------------------------------------------------- frames (traced)


def frames_of(world: env.World, rcfg: render.RenderConfig, overview_fovy: float, state: env.State):
    """The camera images of one state: pairs (3, H, 2W, 3) and overview (H, 2W, 3), uint8."""
    rgba = env.geom_rgba(world, state)
    pairs = render.render_pairs(rcfg, world.model, state.data, rgba, state.lights_off, world.idx.cameras)
    # the overview cell is twice as wide as tall: narrow the camera's fovy so the table fills it
    zoomed = world.model.replace(cam_fovy=world.model.cam_fovy.at[world.idx.overview_cam].set(overview_fovy))
    wide = render.RenderConfig(height=rcfg.height, width=2 * rcfg.width)
    overview = render.render_camera(wide, zoomed, state.data, rgba, state.lights_off, world.idx.overview_cam)
    return pairs, overview


def status_of(state: env.State) -> dict:
    """The fields the status bar shows."""
    return {k: getattr(state, k) for k in STATUS_KEYS}


@functools.partial(jax.jit, static_argnames=("rcfg", "overview_fovy"))
def first_frame(world, state, *, rcfg, overview_fovy):
    """Frames and status of the reset state."""
    return frames_of(world, rcfg, overview_fovy, state), status_of(state)


def _chunk_body(step, rcfg, overview_fovy, world, aux, carry, _):
    """One control step, then the frames and status of the new state."""
    carry, state = step(world, aux, carry)
    return carry, (frames_of(world, rcfg, overview_fovy, state), status_of(state))


@functools.partial(jax.jit, static_argnames=("step", "rcfg", "overview_fovy", "n_steps"))
def run_chunk(world, aux, carry, *, step, rcfg, overview_fovy, n_steps):
    """n_steps control steps: (carry, (frames, status) of each step, each with a leading (n_steps,) axis)."""
    body = functools.partial(_chunk_body, step, rcfg, overview_fovy, world, aux)
    return lax.scan(body, carry, None, length=n_steps)


def strong(tree):
    """Strongly typed copies of the leaves, as a scan returns them: a chunk then compiles once, not
    again on its own output."""
    return jax.tree.map(lambda x: jnp.asarray(x, x.dtype), tree)


# ----------------------------------------------------------------------------- steps


@dataclasses.dataclass(frozen=True)
class ExpertStep:
    """The scripted demonstrator's control step; aux is its expert.Plan, carry the env state."""

    def __call__(self, world, plan, state):
        state = env.step(world, state, expert.action(world, plan, state))
        return state, state


@dataclasses.dataclass(frozen=True)
class PolicyStep:
    """The sweep's closed-loop step (rollout.step: the policy -> action selection -> physics);
    aux = (params, norm, lane), carry a rollout.Carry."""

    spec: base.Policy

    def __call__(self, world, aux, carry):
        params, norm, lane = aux
        carry = rollout.step(world, self.spec, params, norm, lane, carry)
        return carry, carry.state


# ----------------------------------------------------------------------------- composition (host)


def tile(pairs: np.ndarray, overview: np.ndarray) -> np.ndarray:
    """(3, H, 2W, 3) pairs (head, right wrist, left wrist) + overview (H, 2W, 3) -> (2H, 4W, 3) RGB."""
    head, wrist_r, wrist_l = pairs
    return np.concatenate([np.concatenate([overview, head], 1), np.concatenate([wrist_l, wrist_r], 1)], 0)


def put_text(img, text, org, scale, colour=(255, 255, 255)):
    """Text on a dark box, readable on any background (img is BGR, edited in place)."""
    thick = max(1, round(1.6 * scale))
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x, y = org
    cv2.rectangle(img, (x - 3, y - th - 3), (x + tw + 3, y + base), (25, 25, 25), -1)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def status_line(world: env.World, label: str, status: dict) -> tuple[str, tuple[int, int, int]]:
    """Status text and its BGR colour; `label` names the episode, e.g. 'single | basic | PTE f=10'."""
    n = world.cfg.n_blocks
    t = int(status["t"]) * world.cfg.ctrl_dt
    text = (f"t {t:5.2f} s | {label} | sorted {int(np.sum(status['sorted']))}/{n}"
            f" wrong {int(np.sum(status['wrong']))} dropped {int(np.sum(status['dropped']))}")
    if bool(status["success"]):
        placed = (f", placed at {float(status['placed_time']):.2f} s" if bool(status["placed"]) else ", not placed yet")
        return text + f" | SUCCESS at {float(status['success_time']):.2f} s{placed}", (90, 220, 90)
    if bool(status["done"]):
        return text + f" | FAILED: {env.FAILURES[int(status['failure'])]}", (80, 80, 240)
    return text + " | running", (255, 255, 255)


def compose(world: env.World, label: str, pairs, overview, status: dict) -> np.ndarray:
    """One BGR video frame (2H + bar, 4W, 3): tiled cameras, cell labels, status bar."""
    h = pairs.shape[1]
    img = np.ascontiguousarray(tile(pairs, overview)[..., ::-1])
    scale = max(0.35, h / 480)
    cells = (("overview", 0, 0), ("head", 0, 1), ("left wrist", 1, 0), ("right wrist", 1, 1))
    for text, r, c in cells:
        put_text(img, text, (c * img.shape[1] // 2 + 6, r * h + int(22 * scale) + 4), scale)
    bar = np.full((int(40 * scale) + 12, img.shape[1], 3), 30, np.uint8)
    text, colour = status_line(world, label, status)
    # shrink the text to the bar's width (small videos), but keep it legible
    width = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale * 1.1, max(1, round(1.76 * scale)))[0][0]
    fit = min(scale * 1.1, scale * 1.1 * (bar.shape[1] - 16) / width) if width else scale * 1.1
    put_text(bar, text, (8, bar.shape[0] - int(12 * scale) - 4), max(0.3, fit), colour)
    return np.concatenate([img, bar], 0)


# ----------------------------------------------------------------------------- the writer loop


def _open_writer(out: Path, fps: float, size: tuple[int, int]):
    """(cv2.VideoWriter on a fresh temp file beside `out`, its path)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp.mp4")
    os.close(fd)
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    if not writer.isOpened():
        os.unlink(tmp)
        raise RuntimeError(f"cv2.VideoWriter could not open {tmp} (mp4v)")
    return writer, Path(tmp)


def write(out, world: env.World, step, aux, carry, state: env.State, label: str, steps: int,
          vcfg: VideoConfig = VideoConfig(), log=print) -> Written:
    """Run `step` from `carry` (whose env state is `state`) and write the episode's video to `out`.

    Args:
      out: the .mp4 path (written atomically).
      world: the env; step: hashable `step(world, aux, carry) -> (carry, state)`; aux: its constants.
      label: middle part of the status bar, e.g. 'single | basic | PTE f=10'.
      steps: at most this many control steps; the video stops `vcfg.tail_s` after done anyway.
      log: called with progress lines (None: quiet).
    Returns:
      Written(path, frames, fps, size, status): frames = 1 (the reset state) + control steps shown.
    """
    out, log = Path(out), log or (lambda *_: None)
    fps = vcfg.fps or world.cfg.ctrl_hz
    tail = math.ceil(vcfg.tail_s * world.cfg.ctrl_hz)
    n_steps = max(1, min(vcfg.chunk, steps))
    chunk = functools.partial(run_chunk, step=step, rcfg=vcfg.rcfg, overview_fovy=vcfg.overview_fovy,
                              n_steps=n_steps)
    frames, status = jax.device_get(first_frame(world, state, rcfg=vcfg.rcfg, overview_fovy=vcfg.overview_fovy))
    first = compose(world, label, *frames, status)
    writer, tmp = _open_writer(out, fps, (first.shape[1], first.shape[0]))
    shown, done_at, t0 = 0, None, time.perf_counter()
    more = lambda: shown < steps and (done_at is None or shown < done_at + tail)
    try:
        writer.write(first)
        carry = strong(carry)
        while more():
            carry, (frames, trace) = chunk(world, aux, carry)  # the carry stays on the device
            (pairs, overview), trace = jax.device_get((frames, trace))
            for i in range(n_steps):
                if not more():
                    break
                status = {k: v[i] for k, v in trace.items()}
                done_at = shown if done_at is None and bool(status["done"]) else done_at
                writer.write(compose(world, label, pairs[i], overview[i], status))
                shown += 1
            log(f"  {shown} steps ({shown / world.cfg.ctrl_hz:.1f} s), {time.perf_counter() - t0:.0f} s wall")
        writer.release()
        os.replace(tmp, out)
    except BaseException:
        writer.release()
        tmp.unlink(missing_ok=True)
        raise
    done = Written(out, shown + 1, fps, (first.shape[1], first.shape[0]), status)
    log(f"wrote {out}: {done.frames} frames at {fps:g} fps, {done.size[0]}x{done.size[1]}, "
        f"{out.stat().st_size / 1e6:.2f} MB; " + status_line(world, label, status)[0])
    return done


# ----------------------------------------------------------------------------- episodes


_reset = jax.jit(env.reset)  # condition traced: one compile for every condition
_init = jax.jit(rollout.init, static_argnames=("spec",))
_plan = jax.jit(expert.plan, static_argnums=3)


def condition_index(condition, episode: int = 0) -> int:
    """A name from env.CONDITIONS, an index, or 'all' (episode e of a sweep has condition e % 4)."""
    if condition == "all":
        return episode % len(env.CONDITIONS)
    if isinstance(condition, str):
        if condition not in env.CONDITIONS:
            raise ValueError(f"condition={condition!r}: allowed {env.CONDITIONS} or 'all'")
        return env.CONDITIONS.index(condition)
    if not 0 <= int(condition) < len(env.CONDITIONS):
        raise ValueError(f"condition={condition}: allowed 0..{len(env.CONDITIONS) - 1}")
    return int(condition)


def expert_video(world: env.World, out, condition=0, seed: int = 0, vcfg: VideoConfig = VideoConfig(),
                 max_seconds: float | None = None, ecfg: expert.ExpertConfig | None = None, log=print) -> Written:
    """One scripted-demonstrator episode (the demonstrations' ExpertConfig.for_task by default).

    Stops `vcfg.tail_s` after done, at the planned duration plus the tail, at the env's time limit
    or after `max_seconds`, whichever is first.
    """
    cond = condition_index(condition)
    ecfg = ecfg or expert.ExpertConfig.for_task(world.cfg.task)
    k_reset, k_plan = jax.random.split(jax.random.key(seed))
    state = _reset(world, k_reset, jnp.int32(cond))
    plan = _plan(world, state, k_plan, ecfg)
    hz = world.cfg.ctrl_hz
    steps = min(world.cfg.max_steps, math.ceil(float(expert.duration(plan)) * hz) + math.ceil(vcfg.tail_s * hz))
    if max_seconds is not None:
        steps = min(steps, math.ceil(max_seconds * hz - 1e-6))  # 0.3 s at 20 Hz: 6 steps, not 7
    label = f"{world.cfg.task} | {env.CONDITIONS[cond]} | expert"
    return write(out, world, ExpertStep(), plan, state, state, label, steps, vcfg, log)


def policy_video_of(world: env.World, params, act_cfg, norm, condition, f: int, m: float, seed: int, out,
                    vcfg: VideoConfig = VideoConfig(), episode: int = 0, max_steps: int | None = None,
                    log=print, lane: executor.Lane | None = None, label: str | None = None,
                    spec: base.Policy | None = None) -> Written:
    """One closed-loop policy episode with proleptic variable f: episode `episode` of sweep_f's sweep.

    Args:
      world: env whose image_hw matches the policy's (act_cfg.image_hw, or None without images).
      params, act_cfg, norm: as saved.load returns them.
      condition: a name from env.CONDITIONS, an index, or 'all' (as in sweep_f).
      f, m: the ensembler's proleptic variable (0 <= f < act_cfg.chunk) and weight slope.
      seed, episode: the episode key is sweep.episode_keys(seed, [episode])[0] (evaluation's), as in sweep_f.
      max_steps: cut after this many control steps (default: the env's time limit plus the tail).
      lane, label: any one executor.Lane (adaptive PTE, chunked execution) in place of PTE (f, m),
        and the status bar's name for it.
      spec: how the policy reads (a composed policy's hold or track: saved.spec); None: act_policy.ACTPolicy(act_cfg).
    """
    lane = jax.tree.map(lambda x: x[0], executor.lanes([f], [m])) if lane is None else lane
    executor.check(lane, act_cfg.chunk)
    rollout.check_env(world.cfg, act_cfg)
    cond = condition_index(condition, episode)
    key = sweep.episode_keys(seed, [episode])[0]
    spec = act_policy.ACTPolicy(act_cfg) if spec is None else spec
    carry = _init(world, spec, key, jnp.int32(cond))
    aux = (params, norm, lane)
    steps = max_steps or world.cfg.max_steps + math.ceil(vcfg.tail_s * world.cfg.ctrl_hz)
    label = f"{world.cfg.task} | {env.CONDITIONS[cond]} | " + (label or f"PTE f={f} m={m:g}")
    return write(out, world, PolicyStep(spec), aux, carry, carry.state, label, steps, vcfg, log)


def policy_video(policy_path, task: str, condition, f: int, m: float, seed: int, out_path,
                 vcfg: VideoConfig = VideoConfig(), **kw) -> Written:
    """policy_video_of for the policy saved at `policy_path` (a checkpoint or exported policy), read as it was
    measured (saved.spec) unless kw names a spec."""
    params, act_cfg, norm = saved.load(policy_path)
    kw.setdefault("spec", saved.spec(policy_path, act_cfg))
    world = env.make(env.EnvConfig(task=task, **act_cfg.env_images))
    return policy_video_of(world, params, act_cfg, norm, condition, f, m, seed, out_path, vcfg, **kw)

