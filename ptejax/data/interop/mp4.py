"""MP4 video streams for dataset interchange: encode uint8 RGB frames and decode them back (PyAV).

Frame i of a stream is shown at time i / fps exactly (time base 1 / fps, pts = i), the convention
LeRobotDataset v3.0 uses to find an episode's frames in a shared file by timestamp. A short GOP
(g=2, as LeRobot's encoder) lets a reader seek to any frame cheaply; h264 (libx264) because every
decoder reads it. yuv444p, not LeRobot's yuv420p: at our 64x48 per eye a block is a pixel or two
wide, and halving the colour resolution turns blue blocks grey (the task is sorting by colour).
crf 0: lossless coding, because at this size the streams stay small (~600 bytes a frame and eye
against 9 kB raw); what remains is the RGB <-> YUV rounding (see docs/interop.md).
"""
from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np


def _av():
    """PyAV, or one clear line on how to get it."""
    try:
        import av
    except ImportError:
        raise ImportError("video export/import needs PyAV: pip install -e '.[interop]'") from None
    return av


@dataclasses.dataclass(frozen=True)
class Codec:
    """Encoder settings (static)."""

    name: str = "libx264"
    pix_fmt: str = "yuv444p"  # full colour resolution; yuv420p for players that need it
    crf: int = 0  # 0: lossless in YUV (RGB<->YUV rounding alone, <= 2/255); 18: ~40 % smaller, lossy
    gop: int = 2


class Writer:
    """Appends frames (N, H, W, 3) uint8 to one mp4 stream; `close` returns LeRobot's video info."""

    def __init__(self, path, fps: int, hw: tuple[int, int], codec: Codec | None = None):
        """Open path for writing at `fps` frames per second, each frame (H, W)."""
        av = _av()
        h, w = hw
        codec = codec or Codec()
        if codec.pix_fmt == "yuv420p" and (h % 2 or w % 2):
            raise ValueError(f"frame size {h}x{w}: yuv420p needs an even height and width")
        self.path, self.fps, self.hw, self.codec, self.n = path, int(fps), (h, w), codec, 0
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(codec.name, rate=self.fps)
        self.stream.width, self.stream.height, self.stream.pix_fmt = w, h, codec.pix_fmt
        self.stream.codec_context.time_base = Fraction(1, self.fps)
        self.stream.options = {"crf": str(codec.crf), "g": str(codec.gop)}

    def write(self, frames: np.ndarray):
        """Encode frames (N, H, W, 3) uint8, shown at (n, n+1, ...) / fps."""
        av = _av()
        if frames.dtype != np.uint8 or frames.shape[1:] != (*self.hw, 3):
            raise ValueError(f"frames {frames.dtype}{list(frames.shape)}: expected uint8 [N, {self.hw[0]}, "
                             f"{self.hw[1]}, 3]")
        for img in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.n
            self.container.mux(self.stream.encode(frame))
            self.n += 1

    def close(self) -> dict:
        """Flush the encoder, close the file; the stream's info as LeRobot's info.json holds it."""
        self.container.mux(self.stream.encode(None))
        self.container.close()
        h, w = self.hw
        return {"video.height": h, "video.width": w, "video.codec": codec_name(self.path),
                "video.pix_fmt": self.codec.pix_fmt, "video.is_depth_map": False, "video.fps": self.fps,
                "video.channels": 3, "has_audio": False}


def codec_name(path) -> str:
    """The canonical codec name of a file's video stream (e.g. 'h264', 'av1')."""
    with _av().open(str(path)) as c:
        return c.streams.video[0].codec_context.codec.name


class Reader:
    """Reads consecutive runs of frames from mp4 files, decoding each file once front to back."""

    def __init__(self):
        self.path, self.frames, self.next = None, None, 0

    def _open(self, path):
        """(Re)start decoding `path` from its first frame."""
        self.close()
        self.container = _av().open(str(path), format="mp4")  # never sniffed: a playlist named .mp4 would read other files
        stream = self.container.streams.video[0]
        self.tb, self.rate = stream.time_base, stream.average_rate
        self.frames, self.path, self.next = self.container.decode(stream), path, 0

    def read(self, path, start: int, n: int, fps=None) -> np.ndarray:
        """Frames start .. start+n-1 of `path` (by presentation time) as (n, H, W, 3) uint8."""
        if path != self.path or start < self.next:
            self._open(path)
        if fps is not None and abs(float(self.rate) - float(fps)) > 1e-6:
            raise ValueError(f"{path}: video at {float(self.rate):g} fps, expected {float(fps):g}")
        out = []
        for frame in self.frames:
            i = round(frame.pts * self.tb * self.rate)  # presentation index
            self.next = i + 1
            if i < start:
                continue
            if i != start + len(out):
                raise ValueError(f"{path}: frame {start + len(out)} missing (the next decoded is {i})")
            out.append(frame.to_ndarray(format="rgb24"))
            if len(out) == n:
                return np.stack(out)
        raise ValueError(f"{path}: frames {start}..{start + n - 1} requested, the stream ends at frame "
                         f"{self.next - 1}")

    def close(self):
        """Close the open file, if any."""
        if self.frames is not None:
            self.container.close()
        self.path, self.frames = None, None


def count_frames(path) -> int:
    """Number of decoded frames in a file's video stream."""
    with _av().open(str(path)) as c:
        return sum(1 for _ in c.decode(c.streams.video[0]))
