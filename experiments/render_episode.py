"""Write an MP4 of one episode: the three stereo pairs tiled with an overview camera, time and status on top.

Usage: python experiments/render_episode.py [--task four] [--condition 0] [--seed 0] [--res 320x240]
                                            [--chunk 50] [--tail 1.5] [--out runs/videos/expert_<task>.mp4]

The scripted expert (ptejax.expert) plans the episode at reset and acts open loop. The episode runs in
jitted lax.scan chunks of --chunk control steps, each returning its frames (rendered by ptejax.render
after every step), which are written as they come so memory stays bounded. Frame layout (each cell
H x 2W, --res per eye):
    overview camera      | head pair (left | right eye)
    left wrist pair      | right wrist pair
    status bar: time, task, condition, blocks sorted / wrong / dropped, outcome
The video plays in real time (--fps defaults to the control rate). It stops --tail seconds after the
episode is done, at the planned duration plus --tail, at the env's time limit or after --max-seconds,
whichever is first.
The file is written under a temporary name and renamed when complete.
"""
import argparse
import functools
import math
import os
import time

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ptejax import env, expert, render

STATUS_KEYS = ("t", "sorted", "wrong", "dropped", "success", "done", "failure", "success_time")


def parse_res(text: str) -> tuple[int, int]:
    """'320x240' (width x height, per eye) -> (height, width)."""
    w, h = (int(v) for v in text.lower().split("x"))
    if w < 8 or h < 8 or w % 2 or h % 2:
        raise ValueError(f"--res {text}: expected even WxH, each >= 8")
    return h, w


def frames_of(sys, rcfg: render.RenderConfig, overview_fovy: float, state):
    """The camera images of one state: pairs (3, H, 2W, 3) and overview (H, 2W, 3), uint8."""
    rgba = env.geom_rgba(sys, state)
    pairs = render.render_pairs(rcfg, sys.model, state.data, rgba, state.lights_off, sys.idx.cameras)
    # the overview cell is twice as wide as tall: narrow the camera's fovy so the table fills it
    zoomed = sys.model.replace(cam_fovy=sys.model.cam_fovy.at[sys.idx.overview_cam].set(overview_fovy))
    wide = render.RenderConfig(height=rcfg.height, width=2 * rcfg.width)
    overview = render.render_camera(wide, zoomed, state.data, rgba, state.lights_off, sys.idx.overview_cam)
    return pairs, overview


def status_of(state) -> dict:
    """The fields the status bar shows."""
    return {k: getattr(state, k) for k in STATUS_KEYS}


def chunk_body(sys, plan, rcfg, overview_fovy, state, _):
    """One expert control step, then the frames and status of the new state."""
    state = env.step(sys, state, expert.act(sys, plan, state))
    return state, (frames_of(sys, rcfg, overview_fovy, state), status_of(state))


def make_chunk(sys, plan, rcfg, overview_fovy: float, n_steps: int):
    """Jitted: state -> (state after n_steps, frames and status of each of those steps)."""
    body = functools.partial(chunk_body, sys, plan, rcfg, overview_fovy)
    return jax.jit(lambda state: lax.scan(body, state, None, length=n_steps))


def tile(pairs: np.ndarray, overview: np.ndarray) -> np.ndarray:
    """(3, H, 2W, 3) pairs (head, right wrist, left wrist) + overview -> (2H, 4W, 3) RGB."""
    head, wrist_r, wrist_l = pairs
    return np.concatenate([np.concatenate([overview, head], 1), np.concatenate([wrist_l, wrist_r], 1)], 0)


def put_text(img, text, org, scale, colour=(255, 255, 255)):
    """Text on a dark box, readable on any background (img is BGR, edited in place)."""
    thick = max(1, round(1.6 * scale))
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x, y = org
    cv2.rectangle(img, (x - 3, y - th - 3), (x + tw + 3, y + base), (25, 25, 25), -1)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)


def status_line(sys, cfg, status: dict) -> tuple[str, tuple[int, int, int]]:
    """Status text and its BGR colour."""
    n = sys.cfg.n_blocks
    t = int(status["t"]) * sys.cfg.ctrl_dt
    text = (f"t {t:5.2f} s | {cfg.task} | {env.CONDITIONS[cfg.condition]} | sorted {int(status['sorted'].sum())}/{n}"
            f" wrong {int(status['wrong'].sum())} dropped {int(status['dropped'].sum())}")
    if bool(status["success"]):
        return text + f" | SUCCESS at {float(status['success_time']):.2f} s", (90, 220, 90)
    if bool(status["done"]):
        return text + f" | FAILED: {env.FAILURES[int(status['failure'])]}", (80, 80, 240)
    return text + " | running", (255, 255, 255)


def compose(sys, cfg, pairs, overview, status) -> np.ndarray:
    """One BGR video frame: tiled cameras, cell labels, status bar."""
    h = pairs.shape[1]
    img = np.ascontiguousarray(tile(pairs, overview)[..., ::-1])
    scale = max(0.35, h / 480)
    labels = (("overview", 0, 0), ("head", 0, 1), ("left wrist", 1, 0), ("right wrist", 1, 1))
    for text, r, c in labels:
        put_text(img, text, (c * img.shape[1] // 2 + 6, r * h + int(22 * scale) + 4), scale)
    bar = np.full((int(40 * scale) + 12, img.shape[1], 3), 30, np.uint8)
    text, colour = status_line(sys, cfg, status)
    put_text(bar, text, (8, bar.shape[0] - int(12 * scale) - 4), scale * 1.1, colour)
    return np.concatenate([img, bar], 0)


def run(cfg):
    """Simulate, render and write the video; returns the final status."""
    h, w = parse_res(cfg.res)
    rcfg = render.RenderConfig(height=h, width=w)
    sys = env.make(env.EnvConfig(task=cfg.task))
    k_reset, k_plan = jax.random.split(jax.random.key(cfg.seed))
    state = jax.jit(lambda k: env.reset(sys, k, condition=cfg.condition))(k_reset)
    # strong types, as env.step returns them: the chunk then compiles once, not again on its own output
    state = jax.tree.map(lambda x: jnp.asarray(x, x.dtype), state)
    plan = jax.jit(lambda s, k: expert.plan(sys, s, k))(state, k_plan)
    fps = cfg.fps or sys.cfg.ctrl_hz
    tail = math.ceil(cfg.tail * sys.cfg.ctrl_hz)
    limit = min(sys.cfg.max_steps, math.ceil(float(expert.duration(plan)) * sys.cfg.ctrl_hz) + tail)
    if cfg.max_seconds is not None:
        limit = min(limit, math.ceil(cfg.max_seconds * sys.cfg.ctrl_hz))
    chunk = make_chunk(sys, plan, rcfg, cfg.overview_fovy, cfg.chunk)
    pairs, overview = jax.jit(functools.partial(frames_of, sys, rcfg, cfg.overview_fovy))(state)

    out = cfg.out or f"runs/videos/expert_{cfg.task}.mp4"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    tmp = os.path.join(os.path.dirname(out) or ".", "." + os.path.basename(out) + ".tmp.mp4")
    first = compose(sys, cfg, np.asarray(pairs), np.asarray(overview), jax.device_get(status_of(state)))
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (first.shape[1], first.shape[0]))
    if not writer.isOpened():
        raise RuntimeError(f"cv2.VideoWriter could not open {tmp} (mp4v)")
    writer.write(first)
    steps, done_at, t0 = 0, None, time.perf_counter()
    try:
        while steps < limit and (done_at is None or steps < done_at + tail):
            state, ((pairs, overview), status) = chunk(state)
            pairs, overview, status = np.asarray(pairs), np.asarray(overview), jax.device_get(status)
            for i in range(cfg.chunk):
                if steps >= limit or (done_at is not None and steps >= done_at + tail):
                    break
                s = {k: v[i] for k, v in status.items()}
                done_at = steps if done_at is None and bool(s["done"]) else done_at
                writer.write(compose(sys, cfg, pairs[i], overview[i], s))
                steps += 1
            print(f"  {steps} steps ({steps / sys.cfg.ctrl_hz:.1f} s), {time.perf_counter() - t0:.0f} s wall",
                  flush=True)
    finally:
        writer.release()
    os.replace(tmp, out)
    final = {k: v[i] for k, v in status.items()} if steps else status_of(state)
    print(f"wrote {out}: {steps + 1} frames at {fps:g} fps, {first.shape[1]}x{first.shape[0]}; "
          + status_line(sys, cfg, final)[0])
    return final


def parse_args():
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="four", choices=sorted(env.TASKS))
    p.add_argument("--condition", type=int, default=0, choices=range(len(env.CONDITIONS)),
                   help="0 basic, 1 boxes swapped, 2 lights off, 3 both")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--res", default="320x240", help="per-eye width x height (up to 640x480)")
    p.add_argument("--chunk", type=int, default=50, help="control steps per jitted scan")
    p.add_argument("--tail", type=float, default=1.5, help="seconds shown after the episode is done")
    p.add_argument("--max-seconds", type=float, default=None, help="cut the video after this much sim time")
    p.add_argument("--overview-fovy", type=float, default=28.0, help="overview camera fovy (deg) in the video")
    p.add_argument("--fps", type=float, default=None, help="default: the control rate (real time)")
    p.add_argument("--out", default=None, help="default: runs/videos/expert_<task>.mp4")
    return p.parse_args()


if __name__ == "__main__":
    run(parse_args())
