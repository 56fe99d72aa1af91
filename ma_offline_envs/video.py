"""Videos of episodes: frames streamed to an encoder as they are made, headless MuJoCo rendering, labels.

    with VideoWriter("episode.mp4", fps=20) as video:
        for frame in frames:          # any iterable of (H, W, 3) uint8 arrays
            video.write(frame)

Nothing keeps the frames: memory does not grow with the episode's length.
MP4 is H.264 (yuv420p, plays everywhere), encoded by the ffmpeg that the
`imageio-ffmpeg` wheel ships (no system ffmpeg needed); a GIF is written by
Pillow frame by frame, each frame with its own palette, so it streams too.

MuJoCo frames come from `MujocoFrames`, an offscreen renderer on the
environment's own model and data with a chosen camera (the robot's tracking
camera ``"track"`` by default where the model has one, else a free camera that
follows the root body), no shadows by default (software OpenGL, Mesa's
llvmpipe on a machine without a GPU, renders 10x faster without them), and the
floor drawn without end (Gymnasium's ends 40 m from the start). On a
machine with no display the OpenGL backend is EGL if it works, else OSMesa
(`headless_gl_backend`); `MUJOCO_GL` set by the user wins.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

VIDEO_SUFFIXES = (".mp4", ".gif")
TRACKING_CAMERA = "track"  # the camera Gymnasium's locomotion models define to follow the robot
DEFAULT_SIZE = (320, 240)  # width, height of MuJoCo frames
GL_PACKAGES = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}  # Debian packages


class HeadlessGLError(OSError):
    """No OpenGL backend can render here."""


# ---------------------------------------------------------------------------
# Headless OpenGL


_PROBE = """
import os, sys
os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = sys.argv[1]
import importlib
GLContext = importlib.import_module("mujoco." + sys.argv[1]).GLContext
context = GLContext(8, 8)
context.make_current()
context.free()
"""
_backend: str | None = None


def _display_available() -> bool:
    return sys.platform != "linux" or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def headless_gl_backend() -> str:
    """The OpenGL backend MuJoCo renders offscreen with: ``MUJOCO_GL`` if set, else "glfw" where there is a display,
    else "egl" if an EGL context can be made, else "osmesa"; `HeadlessGLError` naming the packages to install if
    neither works. Probed once per process, in a child process (a failed backend cannot be unloaded)."""
    global _backend
    if _backend is not None:
        return _backend
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        _backend = chosen
        return chosen
    if _display_available():
        _backend = "glfw"
        return _backend
    errors = {}
    for backend in ("egl", "osmesa"):
        probe = subprocess.run([sys.executable, "-c", _PROBE, backend], capture_output=True, text=True, timeout=60)
        if probe.returncode == 0:
            _backend = backend
            return backend
        errors[backend] = (probe.stderr.strip().splitlines() or ["failed"])[-1]
    raise HeadlessGLError(
        "MuJoCo cannot render on this machine without a display: neither EGL nor OSMesa works "
        f"(egl: {errors['egl']}; osmesa: {errors['osmesa']}). Install one, e.g. `apt-get install -y {GL_PACKAGES['osmesa']}` "
        f"(or {GL_PACKAGES['egl']} for EGL), or set MUJOCO_GL"
    )


def _gl_context(width: int, height: int) -> Any:
    backend = headless_gl_backend()
    os.environ.setdefault("MUJOCO_GL", backend)  # what Gymnasium's own renderer then uses too
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.glfw import GLContext
        context = GLContext(width, height)
        context.make_current()
    except Exception as err:  # noqa: BLE001 - each backend fails its own way (ImportError, RuntimeError, ctypes errors)
        package = GL_PACKAGES.get(backend, "an OpenGL driver")
        raise HeadlessGLError(f"MuJoCo cannot render with MUJOCO_GL={backend}: {err}; install {package} or set MUJOCO_GL") from None
    return context


# ---------------------------------------------------------------------------
# MuJoCo frames


class MujocoFrames:
    """Offscreen RGB frames of a MuJoCo model and data (a robot's ``model``/``data``), from one camera.

    `camera`: a camera name of the model; None picks ``"track"`` where the model
    has it, else a free camera that follows body 1 (the robot's root).
    `shadows`: MuJoCo's shadow maps, off by default (slow in software OpenGL).
    """

    def __init__(self, model: Any, data: Any, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], camera: str | None = None,
                 shadows: bool = False) -> None:  # fmt: skip
        import mujoco

        if width < 1 or height < 1:
            raise ValueError(f"frame size must be positive, got {width}x{height}")
        self.model, self.data, self.width, self.height = model, data, int(width), int(height)
        self.camera = mujoco.MjvCamera()
        camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera or TRACKING_CAMERA)
        if camera is not None and camera_id < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"the model has no camera {camera!r}; its cameras: {names or 'none'}")
        if camera_id >= 0:
            self.camera.type, self.camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, camera_id
            self.camera_name = camera or TRACKING_CAMERA
        else:
            mujoco.mjv_defaultFreeCamera(model, self.camera)
            self.camera.type, self.camera.trackbodyid = mujoco.mjtCamera.mjCAMERA_TRACKING, min(1, model.nbody - 1)
            self.camera_name = "tracking free camera"
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        self._gl = _gl_context(self.width, self.height)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._option, self._perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
        self._viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        self._pixels = np.empty((self.height, self.width, 3), dtype=np.uint8)
        # Gymnasium's floors end 40 m from the start, and a running robot leaves them within a minute. A plane's size is
        # for drawing only (it collides everywhere) and a zero half-size draws it endlessly: the scene gets that, the
        # model keeps its own.
        self._floors = np.flatnonzero((model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) & (model.geom_size[:, 0] > 0))

    def __call__(self) -> np.ndarray:
        """The current frame, (height, width, 3) uint8, a new array."""
        import mujoco

        self._gl.make_current()
        sizes = self.model.geom_size[self._floors, 0].copy()
        self.model.geom_size[self._floors, 0] = 0
        try:
            mujoco.mjv_updateScene(self.model, self.data, self._option, self._perturb, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        finally:
            self.model.geom_size[self._floors, 0] = sizes
        mujoco.mjr_render(self._viewport, self._scene, self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._viewport, self._context)
        return self._pixels[::-1].copy()

    def close(self) -> None:
        if self._gl is not None:
            self._context.free()
            self._gl.free()
            self._gl = None


def frame_source(env: Any, *, camera: str | None = None, width: int | None = None, height: int | None = None,
                 shadows: bool = False) -> tuple[Any, Any]:  # fmt: skip
    """A callable returning `env`'s current RGB frame, and a function that releases it.

    MaMuJoCo environments render through `MujocoFrames` (camera, size and
    shadows apply); any other environment must have been made with
    ``render_mode="rgb_array"`` and renders itself (`camera` is then an error).
    """
    inner = getattr(env, "unwrapped", env)
    mamujoco = getattr(inner, "mamujoco_env", None)
    if mamujoco is not None:
        robot = mamujoco.single_agent_env.unwrapped
        frames = MujocoFrames(robot.model, robot.data, width or DEFAULT_SIZE[0], height or DEFAULT_SIZE[1], camera, shadows)
        return frames, frames.close
    if camera is not None or width is not None or height is not None:
        raise ValueError(f"--camera, --width and --height apply to MuJoCo environments; {type(inner).__name__} renders at its own size")
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("the environment must be made with render_mode='rgb_array' to record it")
    return env.render, lambda: None


def render_fps(env: Any, every: int = 1) -> float:
    """The environment's ``render_fps`` (30 without one), divided by `every`: a video of every `every`-th frame then
    plays in real time."""
    metadata = getattr(getattr(env, "unwrapped", env), "metadata", None) or getattr(env, "metadata", {})
    return float(metadata.get("render_fps") or 30) / every


# ---------------------------------------------------------------------------
# Labels


def label_frame(frame: np.ndarray, text: str) -> np.ndarray:
    """`frame` with `text` in a dark band across its top (drawn over the frame; the size is kept)."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.fromarray(frame)
    size = max(8, frame.shape[0] // 20)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one bitmap size
        font = ImageFont.load_default()
    draw = ImageDraw.Draw(image, "RGBA")
    left, top, right, bottom = draw.textbbox((4, 2), text, font=font)
    draw.rectangle((0, 0, min(frame.shape[1], right + 4), bottom + 3), fill=(0, 0, 0, 150))
    draw.text((4, 2), text, font=font, fill=(255, 255, 255, 255))
    return np.asarray(image)


def behavior_label(behavior: dict[str, str]) -> str | None:
    """ "agent_0: medium, agent_1: expert" where a multi-agent episode's agents behaved differently; else None."""
    if len(set(behavior.values())) < 2:
        return None
    return ", ".join(f"{agent}: {label}" for agent, label in behavior.items())


# ---------------------------------------------------------------------------
# Writing


class VideoWriter:
    """Stream frames into an MP4 (H.264) or GIF file; the format follows the suffix. Use as a context manager.

    The size is fixed by the first frame. Frames of odd width or height are
    padded by one pixel for MP4 (yuv420p needs even sizes).
    """

    def __init__(self, path: str | os.PathLike, fps: float, quality: int = 23) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in VIDEO_SUFFIXES:
            raise ValueError(f"a video must be one of {', '.join(VIDEO_SUFFIXES)}, got {self.path.name!r}")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.fps, self.quality = float(fps), int(quality)
        self.frames = 0
        self._encoder: Any = None
        self._size: tuple[int, int] | None = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close(failed=exc[0] is not None)

    def _open(self, width: int, height: int) -> None:
        import imageio_ffmpeg

        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".gif":
            self._encoder = _GifStream(self.path, self.fps)
            self._size = (width, height)
            return
        options = ["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-crf", str(self.quality), "-preset", "veryfast", "-movflags", "+faststart"]
        self._encoder = imageio_ffmpeg.write_frames(
            str(self.path),
            (width, height),
            fps=self.fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=1,
            output_params=options,
            ffmpeg_log_level="error",
        )
        self._encoder.send(None)  # starts ffmpeg
        self._size = (width, height)

    def write(self, frame: np.ndarray) -> None:
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] not in (3, 4):
            raise ValueError(f"frames must be (height, width, 3) uint8 arrays, got {frame.dtype} {frame.shape}")
        frame = np.ascontiguousarray(frame[..., :3])
        height, width = frame.shape[:2]
        if self._encoder is None:
            self._open(width, height)
        elif (width, height) != self._size:
            raise ValueError(f"every frame must have the first one's size {self._size}, got {(width, height)}")
        self._encoder.send(frame)
        self.frames += 1

    def close(self, failed: bool = False) -> None:
        if self._encoder is not None:
            self._encoder.close()
            self._encoder = None
        if self.frames == 0 and not failed:
            raise ValueError(f"no frames were written to {self.path}")


class _GifStream:
    """An animated GIF written frame by frame, each with its own palette (Pillow's GIF encoder keeps every frame)."""

    def __init__(self, path: Path, fps: float) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed by close()
        self._duration = max(20, round(1000 / fps))  # ms; browsers play delays under 20 ms slowly
        self._started = False

    def send(self, frame: np.ndarray) -> None:
        from PIL import GifImagePlugin, Image

        image = Image.fromarray(frame).quantize(256, method=Image.Quantize.FASTOCTREE)
        if not self._started:
            header, _ = GifImagePlugin.getheader(image, None, {"loop": 0, "duration": self._duration})
            self._file.write(b"".join(header))
            self._started = True
        self._file.write(b"".join(GifImagePlugin.getdata(image, (0, 0), duration=self._duration, disposal=1, include_color_table=True)))

    def close(self) -> None:
        if self._started:
            self._file.write(b";")  # the trailer
        self._file.close()


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike, fps: float) -> int:
    """Stream `frames` into `path` (.mp4 or .gif); returns the number of frames written."""
    with VideoWriter(path, fps) as video:
        for frame in frames:
            video.write(frame)
    return video.frames


def read_video(path: str | os.PathLike) -> tuple[dict[str, Any], Iterable[np.ndarray]]:
    """The metadata (fps, size, ...) and a generator of the (H, W, 3) frames of a video, decoded by ffmpeg."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    width, height = meta["size"]

    def frames() -> Iterable[np.ndarray]:
        for raw in reader:
            yield np.frombuffer(raw, dtype=np.uint8).reshape(height, width, 3)

    return meta, frames()
