"""``spa-mj render``: a recorded run replayed into models/cmd.xml and drawn by MuJoCo's offscreen renderer.

The recorded state of a results folder's ``trajectory.npz`` is sampled at
``fps`` frames per second, posed into the model built for the folder's
``scenario.toml`` (:mod:`spa_mj.view.drive`: the disks at the recorded
angles, the gear, the coupling and the torsion bar from the drive's
kinematics) and rendered by :class:`mujoco.Renderer` from the fixed camera
``side``. The GL backend is MuJoCo's choice from ``MUJOCO_GL``, read when
``mujoco`` is first imported: on Linux the command line sets ``MUJOCO_GL=egl``
when it is unset. The file type follows ``--out``'s extension: ``.mp4`` (H.264,
through imageio-ffmpeg), ``.gif`` or ``.webp`` (animated, through Pillow).
docs/render.md describes the command.
"""

from __future__ import annotations

import math
import os
import secrets
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spa_mj.view.drive import CAMERA, GAP_DRAWN, TWIST_FULL, Poser, pose, visual_model

__all__ = ["FORMATS", "FPS_RANGE", "WIDTH_RANGE", "HEIGHT_RANGE", "MAX_FRAMES", "MAX_ANIMATION_BYTES",
           "GAP_DRAWN", "TWIST_FULL", "CAMERA", "RenderError", "Replay", "load_replay", "frame_times",
           "visual_model", "Poser", "pose", "frames", "write_video", "write_still", "add_arguments", "run"]

FORMATS = {".mp4": "mp4", ".gif": "gif", ".webp": "webp"}
"""``--out`` extension -> file type."""
FPS_RANGE = (1, 60)
"""Frames per second (1/s) accepted by ``--fps``."""
WIDTH_RANGE = (64, 1920)
HEIGHT_RANGE = (64, 1080)
"""Frame sizes (pixels) accepted by ``--width`` and ``--height``."""
MAX_FRAMES = 20000
"""Most frames (duration x fps) one render may have."""
MAX_ANIMATION_BYTES = 300_000_000
"""GIF and WebP are assembled in memory: frames x width x height x (1 byte a pixel for GIF's palette,
3 for WebP's RGB) at most this."""


GL_BACKENDS = ("", "egl", "osmesa", "glfw", "glx", "cgl", "wgl", "enable", "enabled", "on", "true", "1",
               "disable", "disabled", "off", "false", "0")
"""Values of ``MUJOCO_GL`` that MuJoCo accepts (anything else makes ``import mujoco`` fail)."""


class RenderError(ValueError):
    """Bad input to ``spa-mj render`` or no GL backend (exit 2, one line)."""


# ------------------------------------------------------------------ inputs


@dataclass(frozen=True)
class Replay:
    """A recorded run to replay.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time (s), increasing.
    x : ndarray, shape (n, 4)
        The paper's state ``[θ2, θ2', θ1, θ1']`` (rad, rad/s).
    e : ndarray, shape (n,)
        Tracking error ``x1 - xd`` (rad).
    u : ndarray, shape (n,)
        Applied torque (N m).
    scenario : Scenario
        The run's scenario (the plant the model is built for).
    """

    t: np.ndarray
    x: np.ndarray
    e: np.ndarray
    u: np.ndarray
    scenario: object

    @property
    def duration(self) -> float:
        """Recorded time span (s)."""
        return float(self.t[-1] - self.t[0])


def _finite_prefix(t, x, e, u):
    ok = np.isfinite(t) & np.isfinite(x).all(axis=1) & np.isfinite(e) & np.isfinite(u)
    n = len(t) if ok.all() else int(np.argmin(ok))
    return t[:n], x[:n], e[:n], u[:n]


def load_replay(run_dir: str | Path) -> Replay:
    """Read ``trajectory.npz`` and ``scenario.toml`` of a results folder.

    A diverged run is replayed up to its last finite sample.

    Raises
    ------
    RenderError
        The folder or a file is missing or not a run's.
    spa_mj.infra.errors.ScenarioError
        ``scenario.toml`` does not load.
    """
    from spa_mj.scenario import load_scenario

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RenderError(f"{run_dir}: no such results folder")
    for name in ("trajectory.npz", "scenario.toml"):
        if not (run_dir / name).is_file():
            raise RenderError(f"{run_dir}: holds no {name} (not the results folder of a run)")
    try:
        with np.load(run_dir / "trajectory.npz", allow_pickle=False) as z:
            t, x, e, u = (np.asarray(z[k], dtype=float) for k in ("t", "x", "e", "u"))
    except (OSError, ValueError, KeyError) as exc:
        raise RenderError(f"{run_dir / 'trajectory.npz'}: not a readable trajectory ({type(exc).__name__})") from None
    n = len(t)
    if t.ndim != 1 or x.shape != (n, 4) or e.shape != (n,) or u.shape != (n,):
        raise RenderError(f"{run_dir / 'trajectory.npz'}: t, x, e, u do not have the shapes (n,), (n, 4), (n,), (n,)")
    t, x, e, u = _finite_prefix(t, x, e, u)
    if len(t) == 0 or np.any(np.diff(t) <= 0):
        raise RenderError(f"{run_dir / 'trajectory.npz'}: no finite samples at increasing times")
    sc = load_scenario(run_dir / "scenario.toml")
    return Replay(t, x, e, u, sc)


def frame_times(t0: float, duration: float, fps: int) -> np.ndarray:
    """The frame times (s): ``round(duration x fps)`` frames (at least one) ``1/fps`` apart from ``t0``."""
    n = max(1, int(round(duration * fps)))
    return t0 + np.arange(n) / float(fps)


# ------------------------------------------------------------------ frames


def _open_renderer(m, width: int, height: int):
    """A :class:`mujoco.Renderer`, or a RenderError naming the GL backend that could not start."""
    try:
        import mujoco

        return mujoco.Renderer(m, height=height, width=width)
    except Exception as exc:  # MuJoCo's GL backends raise ImportError, OSError, RuntimeError, GLError ...
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        backend = os.environ.get("MUJOCO_GL")
        which = f"MUJOCO_GL={backend}" if backend else "MUJOCO_GL unset: MuJoCo's default, GLFW, needs a display"
        raise RenderError(f"no OpenGL backend could start ({which}): {text[:200]}; "
                          "install EGL (Debian: libegl1 libgl1-mesa-dri) or set MUJOCO_GL (docs/render.md)") from None


def _font(height: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(10, height // 30))
    except TypeError:  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def _overlay(img, lines: list[str], font):
    from PIL import ImageDraw

    draw = ImageDraw.Draw(img, "RGBA")
    text = "\n".join(lines)
    box = draw.multiline_textbbox((8, 6), text, font=font)
    draw.rectangle((box[0] - 5, box[1] - 4, box[2] + 5, box[3] + 4), fill=(255, 255, 255, 200))
    draw.multiline_text((8, 6), text, fill=(0, 0, 0, 255), font=font)
    return img


def _labels(tk: float, e: float, u: float, a: dict, backlash: float) -> list[str]:
    lines = [f"t = {tk:7.3f} s", f"e = {e:+.4f} rad", f"u = {u:+.3f} N m",
             f"twist = {math.degrees(a['twist']):+.2f} deg"]
    if backlash > 0.0:
        side = "+" if a["gap"] > 0 else "-"
        lines[-1] += f"   backlash: {'engaged ' + side if a['contact'] else 'free'}"
    return lines


def frames(replay: Replay, fps: int, width: int, height: int, overlay: bool = False, times=None):
    """Yield ``(t, angles, image)``: the frames of ``replay`` at :func:`frame_times` (or ``times``).

    ``image`` is a ``(height, width, 3)`` uint8 array. The state, e and u are
    interpolated linearly between the recorded samples.

    Raises
    ------
    RenderError
        No GL backend could start (raised before the first frame).
    """
    import mujoco

    plant = replay.scenario.plant.model
    m = visual_model(plant, width, height)
    d = mujoco.MjData(m)
    poser = Poser(m, plant.params.gr, plant.backlash)
    ts = frame_times(replay.t[0], replay.duration, fps) if times is None else np.asarray(times, dtype=float)
    renderer = _open_renderer(m, width, height)
    font = _font(height) if overlay else None
    try:
        for tk in ts:
            x = [np.interp(tk, replay.t, replay.x[:, i]) for i in range(4)]
            a = poser.apply(d, x)
            renderer.update_scene(d, camera=CAMERA)
            img = renderer.render()
            if overlay:
                from PIL import Image

                e, u = np.interp(tk, replay.t, replay.e), np.interp(tk, replay.t, replay.u)
                img = np.asarray(_overlay(Image.fromarray(img), _labels(tk, e, u, a, plant.backlash), font))
            yield float(tk), a, img
    finally:
        renderer.close()


# ------------------------------------------------------------------ writers


def _tmp_name(out: Path) -> Path:
    return out.with_name(f".{out.stem}.spa-mj-tmp-{secrets.token_hex(4)}{out.suffix}")


def _write_mp4(path: Path, images, fps: int, width: int, height: int) -> int:
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, codec="libx264", quality=7,
                                         macro_block_size=2, ffmpeg_log_level="error")
    writer.send(None)
    n = 0
    try:
        for img in images:
            writer.send(np.ascontiguousarray(img))
            n += 1
    finally:
        writer.close()
    return n


def _write_animation(path: Path, kind: str, images, fps: int) -> int:
    from PIL import Image

    pics = []
    for img in images:
        pic = Image.fromarray(img)
        pics.append(pic.quantize(colors=128, method=Image.Quantize.MEDIANCUT) if kind == "gif" else pic)
    # GIF frame delays are whole centiseconds (WebP's whole ms): rounded cumulatively, so that frame k
    # still starts at k/fps to within one tick and the clip lasts duration x fps frames' worth
    tick = 10 if kind == "gif" else 1
    ends = [round(1000.0 * k / fps / tick) * tick for k in range(len(pics) + 1)]
    durations = [b - a for a, b in zip(ends, ends[1:])]
    extra = {"lossless": False, "quality": 80} if kind == "webp" else {"optimize": False, "disposal": 1}
    pics[0].save(path, format=kind.upper(), save_all=True, append_images=pics[1:], duration=durations, loop=0,
                 **extra)
    return len(pics)


def write_video(out: Path, images, fps: int, width: int, height: int) -> int:
    """Write ``images`` to ``out`` (type by extension) through a temporary sibling; returns the frame count.

    Nothing is left at the temporary name on any error or interrupt.
    """
    kind = FORMATS[out.suffix.lower()]
    tmp = _tmp_name(out)
    try:
        n = _write_mp4(tmp, images, fps, width, height) if kind == "mp4" else _write_animation(tmp, kind, images, fps)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return n


def write_still(record, scenario, path: str | Path, width: int = 640, height: int = 480) -> str | None:
    """Write ``model.png``: the drive at the run's last finite sample, with the overlay.

    Returns None when written, else the one-line reason it was skipped (no GL
    backend, a model MuJoCo refuses): the caller records it; nothing is left
    at ``path``.
    """
    path = Path(path)
    try:
        t, x, e, u = _finite_prefix(*(np.asarray(a, dtype=float) for a in (record.t, record.x, record.e, record.u)))
        if len(t) == 0:
            return "no finite sample to draw"
        replay = Replay(t, x, e, u, scenario)
        with warnings.catch_warnings():  # e.g. GLFW's warnings on a machine without a display: the reason is returned
            warnings.simplefilter("ignore")
            gen = frames(replay, 1, width, height, overlay=True, times=[t[-1]])
            try:
                _, _, img = next(gen)
            finally:
                gen.close()  # the renderer and its GL context, now
        from PIL import Image

        tmp = _tmp_name(path)
        try:
            Image.fromarray(img).save(tmp, format="PNG")
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except Exception as exc:  # a figure is never worth the run: record why and carry on
        return str(exc).strip().splitlines()[0][:300] if str(exc).strip() else type(exc).__name__
    return None


# ------------------------------------------------------------------ command line


def add_arguments(p) -> None:
    """``spa-mj render RUN [--out FILE] [--fps N] [--width W --height H] [--overlay]``."""
    from spa_mj.infra.console import int_range

    p.add_argument("run", metavar="RUN", help="results folder of a run (trajectory.npz and scenario.toml)")
    p.add_argument("--out", metavar="FILE",
                   help="video file: .mp4 (H.264), .gif or .webp (animated); default RUN/drive.mp4")
    p.add_argument("--fps", type=int_range(*FPS_RANGE), default=30, metavar="N",
                   help=f"frames per second, {FPS_RANGE[0]}..{FPS_RANGE[1]} (default 30); frames = duration x fps")
    p.add_argument("--width", type=int_range(*WIDTH_RANGE), default=640, metavar="W",
                   help=f"frame width in pixels, {WIDTH_RANGE[0]}..{WIDTH_RANGE[1]} (default 640)")
    p.add_argument("--height", type=int_range(*HEIGHT_RANGE), default=480, metavar="H",
                   help=f"frame height in pixels, {HEIGHT_RANGE[0]}..{HEIGHT_RANGE[1]} (default 480)")
    p.add_argument("--overlay", action="store_true", help="draw t, e(t), u(t) and the twist on every frame")


def _check_out(out: Path, run_dir: Path, width: int, height: int, n_frames: int) -> str:
    from spa_mj.infra.folders import read_manifest

    kind = FORMATS.get(out.suffix.lower())
    if kind is None:
        raise RenderError(f"--out {out}: unknown extension {out.suffix or '(none)'!r}; use .mp4, .gif or .webp")
    if kind == "mp4" and (width % 2 or height % 2):
        raise RenderError(f"--width {width} --height {height}: an .mp4 needs an even width and height")
    if n_frames > MAX_FRAMES:
        raise RenderError(f"{n_frames} frames (duration x fps) is more than {MAX_FRAMES}; lower --fps")
    if kind != "mp4" and n_frames * width * height * (1 if kind == "gif" else 3) > MAX_ANIMATION_BYTES:
        raise RenderError(f"a {kind} of {n_frames} frames of {width}x{height} is too large to assemble in memory; "
                          "lower --fps or the size, or write an .mp4")
    if not out.parent.is_dir():
        raise RenderError(f"--out {out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise RenderError(f"--out {out}: is a folder")
    if os.path.lexists(out):
        man = read_manifest(run_dir) if out.parent.resolve() == run_dir.resolve() else None
        if not (man and out.name in man.get("files", [])):
            raise RenderError(f"--out {out}: exists and was not written by spa-mj render into this run; "
                              "refusing to replace it")
    return kind


def _list_in_manifest(out: Path, run_dir: Path) -> None:
    """A video written into the run's own folder joins its manifest (so the folder stays the tool's own)."""
    import json

    from spa_mj.infra.folders import MANIFEST, read_manifest, write_text_atomic

    if out.parent.resolve() != run_dir.resolve():
        return
    man = read_manifest(run_dir)
    if man is None or out.name in man["files"]:
        return
    man["files"] = sorted([*man["files"], out.name])
    write_text_atomic(run_dir / MANIFEST, json.dumps(man, indent=2) + "\n")


def run(args) -> int:
    """``spa-mj render``: returns the exit status (2 on bad input or without a GL backend)."""
    from spa_mj.engines import EngineError
    from spa_mj.infra.folders import OutFolderError

    try:
        gl = os.environ.get("MUJOCO_GL", "").lower().strip()
        if gl not in GL_BACKENDS:
            raise RenderError(f"MUJOCO_GL={gl[:40]!r} is not a MuJoCo GL backend; use one of egl, osmesa, glfw")
        run_dir = Path(args.run)
        replay = load_replay(run_dir)
        out = Path(args.out) if args.out else run_dir / "drive.mp4"
        n = len(frame_times(replay.t[0], replay.duration, args.fps))
        _check_out(out, run_dir, args.width, args.height, n)
        images = frames(replay, args.fps, args.width, args.height, overlay=args.overlay)
        first = next(images)  # the GL backend starts here, before anything is written

        def all_images():
            yield first[2]
            for _, _, img in images:
                yield img

        try:
            written = write_video(out, all_images(), args.fps, args.width, args.height)
        finally:
            images.close()
        _list_in_manifest(out, run_dir)
    except (RenderError, OutFolderError, EngineError) as exc:
        from spa_mj.infra.console import line as _line

        print(_line(f"spa-mj: error: {exc}"), file=sys.stderr)
        return 2
    print(f"render     {out}   ({written} frames, {args.fps} fps, {args.width}x{args.height}, "
          f"{replay.duration:g} s of {run_dir})")
    return 0
