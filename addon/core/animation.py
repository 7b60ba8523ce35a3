"""What each frame of a rendered animation changes (bpy-free), and the frame files.

Kinds (KINDS: name -> label, description; FIELDS: what each takes besides frames, engine, size):
- "turntable": the camera orbits the study's centre about the vertical (world Z) axis,
  360 degrees over the N frames (the last frame stops one step short of the first, so the
  loop has no repeated frame); with a projection (MIP, MinIP, mean) the orbit is the clinical
  one: orthographic, from the anterior view, about the patient's long axis (projection_orbit);
- "mip-cine": the rotating MIP a PET reader opens first: that orbit with the MIP of the PET
  alone in inverse grey (its window kept);
- "tf-sweep": the spike centre of one modality from A to B (both ends included);
- "fusion-sweep": the fusion ratio from 0 (CT) to 1 (PET);
- "clip": a fly-through: the box clip's lower bound along one axis from 0 to 0.95 of the study
  (front to back for the default axis, anterior-posterior).

Frames are frame_0001.png ... in the output folder, each written under a temporary name and
renamed, so a file that exists is complete: an interrupted run resumes by skipping them. A
manifest (animation.json) records what the folder holds; resuming with other settings is
refused rather than mixing two animations.
"""
from __future__ import annotations

import json
import os

import numpy as np

KINDS = {
    "turntable": ("Turntable", "Orbit the camera once around the study (with a projection: orthographic, "
                               "from the anterior view, about the patient's long axis)"),
    "mip-cine": ("MIP Cine", "The rotating MIP: the PET alone in inverse grey, orthographic, from the anterior "
                             "view about the patient's long axis"),
    "tf-sweep": ("TF Sweep", "Move one modality's spike centre from one value to another"),
    "fusion-sweep": ("Fusion Sweep", "Fusion ratio from CT (0) to PET (1)"),
    "clip": ("Clip Fly-through", "Move the box clip through the study"),
}
FIELDS = {"turntable": (), "mip-cine": (), "tf-sweep": ("modality", "start", "end"), "fusion-sweep": (),
          "clip": ("axis",)}
ORBITS = ("turntable", "mip-cine")     # kinds that turn the camera
ORBIT_MARGIN = 1.05                    # the projected orbit's frame: 5 % around the study's box
MANIFEST = "animation.json"
CLIP_AXES = {"x": 0, "y": 1, "z": 2}


def frame_name(index: int) -> str:
    """1-based frame file name."""
    return f"frame_{index:04d}.png"


def schedule(kind: str, frames: int, start: float | None = None, end: float | None = None) -> np.ndarray:
    """The animated value of each frame: degrees (turntable), the spike centre
    (tf-sweep, from start to end), the ratio (fusion-sweep) or the clip fraction (clip)."""
    if kind not in KINDS:
        raise ValueError(f"unknown animation kind {kind!r}; choose one of {', '.join(KINDS)}")
    if frames < 1:
        raise ValueError("an animation needs at least 1 frame")
    if kind in ORBITS:
        return 360.0 * np.arange(frames) / frames
    if kind == "tf-sweep":
        if start is None or end is None:
            raise ValueError("a TF sweep needs a start and an end centre")
        return np.linspace(float(start), float(end), frames)
    if kind == "fusion-sweep":
        return np.linspace(0.0, 1.0, frames)
    return np.linspace(0.0, 0.95, frames)


def orbit(camera_matrix: np.ndarray, centre, degrees: float) -> np.ndarray:
    """The camera's 4x4 world matrix turned by `degrees` about the vertical axis through centre."""
    a = np.radians(degrees)
    rot = np.eye(4)
    rot[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    to_centre, back = np.eye(4), np.eye(4)
    to_centre[:3, 3] = -np.asarray(centre, float)
    back[:3, 3] = np.asarray(centre, float)
    return back @ rot @ to_centre @ np.asarray(camera_matrix, float)


def projection_orbit(box_lo, box_hi, width: int, height: int) -> dict:
    """The first camera of a projected orbit: orthographic, looking along +Y (the anterior
    view: the patient's left on the image's right, superior up), centred on the box; its
    scale holds the box's horizontal diagonal (every angle of the orbit) and its height, with
    ORBIT_MARGIN. Returns matrix_world (4x4), ortho_scale, clip_start and clip_end (metres)."""
    lo, hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    centre, size = (lo + hi) / 2, hi - lo
    reach = float(np.hypot(size[0], size[1])) / 2          # the box's farthest corner from the axis
    scale = ORBIT_MARGIN * max(2 * reach, float(size[2]) * width / height)
    distance = reach * 2 + 0.1
    pose = np.array([[1, 0, 0, centre[0]], [0, 0, -1, centre[1] - distance], [0, 1, 0, centre[2]],
                     [0, 0, 0, 1]], float)
    return {"matrix_world": pose, "ortho_scale": scale, "clip_start": 1e-3, "clip_end": 2 * distance}


def prepare_folder(out_dir: str, settings: dict) -> list[int]:
    """Create or check the output folder; returns the 1-based frames still to render.

    The folder's animation.json says which animation it holds: resuming with other settings
    is refused, and a folder without one that already holds frame or movie names is refused
    (they are someone else's files). A frame counts as done only if it is this project's
    PNG of the right size; a foreign file under a frame's name is refused, never counted or
    replaced. Only this project's own leftover temporary files are removed."""
    from . import safe_write
    from .errors import InputError
    from .limits import printable
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, MANIFEST)
    if os.path.exists(path):
        try:
            with open(path) as f:
                old = json.load(f)
        except (OSError, ValueError):
            raise InputError(f"{printable(path)} is not an animation record of PET/CT Fusion; "
                             "choose another folder") from None
        if old != settings:
            changed = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
            raise InputError(f"{printable(out_dir)} holds frames of another animation (differs in "
                             f"{', '.join(changed)}); choose another folder or empty it")
    else:
        ours = [n for n in os.listdir(out_dir) if _is_output_name(n)]
        if ours:
            raise InputError(f"{printable(out_dir)} holds {printable(ours[0])} but no {MANIFEST}: those files "
                             "are not this animation's; choose another folder")
        safe_write.write_json(path, settings, "animation record")
    for name in os.listdir(out_dir):
        if safe_write.is_temp_name(name):
            os.remove(os.path.join(out_dir, name))
    width, height = settings["size"]
    todo = []
    for i in range(1, settings["frames"] + 1):
        frame = os.path.join(out_dir, frame_name(i))
        if not os.path.lexists(frame):
            todo.append(i)
            continue
        if not safe_write.is_own_png(frame):
            raise InputError(f"{printable(frame)} was not written by PET/CT Fusion; it is left alone: "
                             "choose another folder")
        try:
            safe_write.check_png(frame, width, height)
        except (OSError, ValueError):
            todo.append(i)   # ours but damaged since: render it again
    return todo


def _is_output_name(name: str) -> bool:
    """frame_0001.png ... and <kind>.mp4: the names an animation writes."""
    import re
    return bool(re.fullmatch(r"frame_\d{4,}\.png", name)) or name in {f"{k}.mp4" for k in KINDS}