"""Rendered animations: turntable, TF sweep, fusion sweep and clip fly-through (core/animation.py
says what each frame changes), as PNG frames and an MP4 through Blender's FFmpeg.

Each frame sets the study's properties (or the camera) and renders a still with the chosen
engine, so a frame shows exactly what `render` shows for those settings. Frames already on
disk are kept: an interrupted run resumes where it stopped. The study and its camera are
restored afterwards.
"""
from __future__ import annotations

import os
import struct

import bpy
import numpy as np

from ..host import bundled, engines
from .. import commands
from . import look as look_module
from ..scene import render_settings, study
from ..core import animation, imageio
from ..core import engines as engine_table
from ..core.errors import InputError
from ..core.modality import KEYS
from ..core import safe_write



def animate_file(blend: str, kind: str, frames: int, out_dir: str, engine: str = "preview", size=None,
                 samples=None, start=None, end=None, modality: str = "ct", axis: str = "y", fps: int = 24,
                 mp4: bool = True, progress=None, projection: str | None = None, look=None) -> dict:
    """animate_scene on the study in `blend`, with a look (commands/look.Look) for this run."""
    scene = commands.open_blend(blend)
    if look is not None:
        look_module.apply(look, scene, study.find_study(scene))
    return animate_scene(scene, kind, frames, out_dir, engine, size, samples, start, end, modality, axis,
                         fps, mp4, progress, projection)


def check_request(kind, frames, engine, modality, axis, fps):
    if kind not in animation.KINDS:
        raise InputError(f"unknown animation kind {kind!r}; choose one of {', '.join(animation.KINDS)}")
    engine_table.get(engine)
    if frames < 1 or fps < 1:
        raise InputError("--frames and --fps must be >= 1")
    if modality not in KEYS or axis not in animation.CLIP_AXES:
        raise InputError(f"--modality is {', '.join(KEYS)}; --axis x, y or z")


def animate_scene(scene, kind, frames, out_dir, engine="preview", size=None, samples=None, start=None,
                  end=None, modality="ct", axis="y", fps=24, mp4=True, progress=None, projection=None) -> dict:
    settings, todo = plan_animation(scene, kind, frames, out_dir, engine, size, samples, start, end,
                                    modality, axis, fps, projection)
    out_dir = os.path.abspath(out_dir)
    render_frames(scene, settings, out_dir, todo, progress)
    return finish(settings, out_dir, len(todo), fps, mp4)


def plan_animation(scene, kind, frames, out_dir, engine="preview", size=None, samples=None, start=None,
                   end=None, modality="ct", axis="y", fps=24, projection=None) -> tuple[dict, list[int]]:
    """Check the request, fix its settings (a tf-sweep's default ends are the window; a MIP
    cine's projection is the MIP; otherwise the projection is the study's unless given) and
    prepare the folder; returns (settings, the 1-based frames still to render). The batch
    command splits those frames over workers (render_frames)."""
    obj = study.find_study(scene)
    if kind == "mip-cine":
        if not obj.petct.has("pet"):
            raise InputError("the study has no PET grid for a MIP cine")
        projection = "mip"
    projection = projection or obj.petct.projection
    engine = engines.resolve(engine, projection)[0]
    check_request(kind, frames, engine, modality, axis, fps)
    size = tuple(size or render_settings.render_size(scene))
    if modality == "mr" and not obj.petct.has_mr():
        raise InputError("the study has no MR grid to sweep (import one with --mr)")
    style = getattr(obj.petct, modality)
    if kind == "tf-sweep":   # default sweep: the modality's window
        start = style.window_lo if start is None else start
        end = style.window_hi if end is None else end
    settings = {"kind": kind, "frames": frames, "engine": engine, "size": list(size), "samples": samples,
                "start": start, "end": end, "modality": modality, "axis": axis, "projection": projection}
    return settings, animation.prepare_folder(os.path.abspath(out_dir), settings)


def render_frames(scene, settings: dict, out_dir: str, indices, progress=None):
    """Render the given 1-based frames of a planned animation into out_dir (each a verified
    PNG renamed into place); the study, camera and every render setting are restored
    afterwards, whatever the outcome."""
    for fraction in frame_steps(scene, settings, out_dir, indices):
        if progress is not None:
            progress(fraction)


def frame_steps(scene, settings: dict, out_dir: str, indices):
    """render_frames one frame per step: a generator that renders the next frame and yields
    the fraction done. Closing it early (Esc in the panel's Render Animation) keeps the frames
    done (a run again resumes) and restores the study, camera and settings as at its end."""
    with render_settings.kept(scene):
        obj = study.find_study(scene)
        kind, modality, axis = settings["kind"], settings["modality"], settings["axis"]
        values = animation.schedule(kind, settings["frames"], settings["start"], settings["end"])
        projection = settings.get("projection") or "composite"
        saved = _save_state(scene, obj, modality)
        if kind in animation.ORBITS and projection != "composite":
            saved["camera"] = _projected_orbit_camera(scene, obj, settings["size"])
        background = (0.0, 0.0, 0.0)
        if kind == "mip-cine":    # the reader's look: the PET alone, inverse grey, its window kept
            obj.petct.fusion_ratio, obj.petct.pet.lut = 1.0, "inverse_grayscale"
            background = (1.0, 1.0, 1.0)    # outside the PET as below its window: white
        # Cycles keeps its scene, volume images and majorant octree from frame to frame, so a
        # frame that moves only the camera (a turntable) skips that preparation; a frame that
        # changes the transfer function or the fusion builds the octree again (its density changed).
        scene.render.use_persistent_data = settings["engine"] == "cycles" or scene.render.use_persistent_data
        try:
            for n, index in enumerate(indices):
                _apply(scene, obj, kind, float(values[index - 1]), modality, axis, saved)
                image, _ = commands.render_frame(scene, settings["engine"], tuple(settings["size"]),
                                                 settings["samples"], projection=projection, background=background)
                _write_frame(image, out_dir, index)
                yield (n + 1) / len(indices)
        finally:
            _restore_state(scene, obj, modality, saved)


def finish(settings: dict, out_dir: str, rendered: int, fps: int = 24, mp4: bool = True) -> dict:
    """The animation's record once its frames exist, and its MP4 (encode_mp4)."""
    frames, size, kind = settings["frames"], tuple(settings["size"]), settings["kind"]
    paths = [os.path.join(out_dir, animation.frame_name(i)) for i in range(1, frames + 1)]
    record = {"frames": os.path.join(out_dir, "frame_####.png"), "count": frames, "rendered": rendered,
              "resumed_from": frames - rendered, "kind": kind, "engine": settings["engine"], "size": list(size)}
    if mp4:
        movie = os.path.join(out_dir, f"{kind}.mp4")
        encode_mp4(paths, movie, fps, size)
        record.update(mp4=movie, fps=fps, duration_s=round(mp4_duration_s(movie), 3))
    return record


CAMERA_FIELDS = ("type", "ortho_scale", "clip_start", "clip_end", "sensor_fit", "shift_x", "shift_y")


def _save_state(scene, obj, modality):
    p = obj.petct
    return {"camera": np.array(scene.camera.matrix_world), "centre": getattr(p, modality).centre,
            "ratio": p.fusion_ratio, "clip_min": tuple(p.clip_min), "pet_lut": p.pet.lut,
            "camera_data": {k: getattr(scene.camera.data, k) for k in CAMERA_FIELDS},
            "original_camera": np.array(scene.camera.matrix_world),
            "study_centre": np.mean([obj.matrix_world @ _vec(c) for c in obj.bound_box], axis=0)}


def _projected_orbit_camera(scene, obj, size) -> np.ndarray:
    """The scene camera set to a projected orbit's first view (animation.projection_orbit,
    over the study's world box); returns its matrix, the one the orbit turns."""
    corners = np.array([obj.matrix_world @ _vec(c) for c in obj.bound_box])
    start = animation.projection_orbit(corners.min(axis=0), corners.max(axis=0), *size)
    cam = scene.camera.data
    cam.type, cam.ortho_scale, cam.sensor_fit = "ORTHO", start["ortho_scale"], "AUTO"
    cam.clip_start, cam.clip_end, cam.shift_x, cam.shift_y = start["clip_start"], start["clip_end"], 0.0, 0.0
    return start["matrix_world"]


def _vec(c):
    from mathutils import Vector
    return Vector(c)


def _restore_state(scene, obj, modality, saved):
    from mathutils import Matrix
    p = obj.petct
    scene.camera.matrix_world = Matrix(saved["original_camera"].tolist())
    for key, value in saved["camera_data"].items():
        if getattr(scene.camera.data, key) != value:
            setattr(scene.camera.data, key, value)
    getattr(p, modality).centre = saved["centre"]
    p.fusion_ratio = saved["ratio"]
    p.clip_min = saved["clip_min"]
    if p.pet.lut != saved["pet_lut"]:
        p.pet.lut = saved["pet_lut"]


def _apply(scene, obj, kind, value, modality, axis, saved):
    from mathutils import Matrix
    p = obj.petct
    if kind in animation.ORBITS:
        scene.camera.matrix_world = Matrix(animation.orbit(saved["camera"], saved["study_centre"], value).tolist())
    elif kind == "tf-sweep":
        getattr(p, modality).centre = value
    elif kind == "fusion-sweep":
        p.fusion_ratio = value
    else:
        lo = list(saved["clip_min"])
        lo[animation.CLIP_AXES[axis]] = value
        p.clip_min = lo


def _write_frame(image, out_dir, index):
    """A verified PNG renamed into place (imageio.write_png): a frame on disk is complete."""
    imageio.write_png(image, os.path.join(out_dir, animation.frame_name(index)))


def encode_mp4(frame_paths, out_path, fps, size):
    """H.264 MP4 of the frames through Blender's FFmpeg (a temporary sequencer scene),
    written under a temporary name, checked for its movie header, then renamed."""
    scene = bpy.data.scenes.new("petct_encode")
    try:
        with safe_write.replacing(out_path, safe_write.check_mp4, "movie") as tmp:
            editor = scene.sequence_editor_create()
            strips = editor.strips if hasattr(editor, "strips") else editor.sequences
            strip = strips.new_image("frames", frame_paths[0], channel=1, frame_start=1)
            for path in frame_paths[1:]:
                strip.elements.append(os.path.basename(path))
            r = scene.render
            r.resolution_x, r.resolution_y = size
            r.resolution_percentage = 100
            r.fps, r.fps_base = fps, 1.0
            scene.frame_start, scene.frame_end = 1, len(frame_paths)
            settings = r.image_settings
            if hasattr(settings, "media_type"):   # Blender 5: images and videos are separate kinds
                settings.media_type = "VIDEO"
            settings.file_format = "FFMPEG"
            r.ffmpeg.format, r.ffmpeg.codec = "MPEG4", "H264"
            r.ffmpeg.constant_rate_factor = "HIGH"
            r.use_file_extension = False
            r.filepath = tmp
            with bundled.quiet_stdout():
                bpy.ops.render.render(animation=True, scene=scene.name)
            if not os.path.isfile(tmp):
                raise InputError("Blender's FFmpeg wrote no MP4 (is this Blender built with FFmpeg?)")
    finally:
        bpy.data.scenes.remove(scene)


def mp4_duration_s(path: str) -> float:
    """Duration from the MP4's movie header (moov/mvhd): duration / timescale."""
    with open(path, "rb") as f:
        data = f.read()
    i = data.find(b"mvhd")
    if i < 0:
        raise InputError(f"{path} has no movie header")
    version = data[i + 4]
    if version == 1:
        timescale, duration = struct.unpack(">IQ", data[i + 24:i + 36])
    else:
        timescale, duration = struct.unpack(">II", data[i + 16:i + 24])
    return duration / timescale
