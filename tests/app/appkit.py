"""Helpers of the application tests: running commands and scripts in blender-app, and
reading what they leave (see conftest.py)."""
import json
import os
import shutil
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")
IN_CI = os.environ.get("CI", "").lower() == "true"
TOOL = os.path.join(os.path.dirname(ROOT), "shared", "tools", "blender-app")
OUT = os.path.join(ROOT, "out", "app-tests")
SCRIPTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "scripts")


class App:
    def __init__(self, profile: str, zip_path: str):
        self.profile, self.zip_path = profile, zip_path

    def env(self, extra=None) -> list:
        pairs = {"BLENDER_USER_RESOURCES": self.profile, **(extra or {})}
        return ["env", *[f"{k}={v}" for k, v in pairs.items()]]

    def run(self, args, timeout=600, env=None, check=False, screen=None) -> subprocess.CompletedProcess:
        """Any command in the application's chroot, in the checkout, with the profile;
        `screen` (e.g. "500x500x24") sizes the virtual screen."""
        tool_env = dict(os.environ, **({"BLENDER_APP_SCREEN": screen} if screen else {}))
        # A session of its own, so a timeout ends Blender in the chroot too, not only the tool.
        with subprocess.Popen([TOOL, "run", *self.env(env), *args], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=ROOT, env=tool_env,
                              start_new_session=True) as p:
            try:
                out, err = p.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)
                out, err = p.communicate()
                err += f"\n(killed after {timeout} s)"
        proc = subprocess.CompletedProcess(p.args, p.returncode, out, err)
        if check and proc.returncode:
            raise AssertionError(f"{args} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
        return proc

    def blender_cli(self, *args, timeout=600, env=None) -> subprocess.CompletedProcess:
        """`blender -b -c petct ARGS` in the application."""
        return self.run(["blender", "-b", "-c", "petct", *args], timeout=timeout, env=env)

    def script(self, name: str, blend: str | None = None, out: str | None = None, timeout=600,
               env=None, background=False, args=(), screen=None) -> dict:
        """Run tests/app/scripts/NAME.py in the application (with its window unless
        background); returns result.json (the driver's) with 'stdout' and 'stderr' added."""
        out = out or os.path.join(OUT, name)
        shutil.rmtree(out, ignore_errors=True)
        os.makedirs(out)
        cmd = ["blender", *(["-b"] if background else [])]
        if blend:
            cmd.append(blend)
        # A script that fails before its steps start (an error at its top level) ends Blender
        # at once rather than at the driver's watchdog.
        cmd += ["--python-exit-code", "1", "--python", os.path.join(SCRIPTS, f"{name}.py"), "--", *args]
        proc = self.run(cmd, timeout=timeout, env={"PETCT_APP_OUT": out, **(env or {})}, screen=screen)
        path = os.path.join(out, "result.json")
        result = json.load(open(path)) if os.path.isfile(path) else {"ok": False, "error": "no result.json"}
        result.update(stdout=proc.stdout, stderr=proc.stderr, returncode=proc.returncode, out=out)
        return result


def install(profile: str, dist: str) -> "App":
    """Set the application up (idempotent), build the extension zip into `dist`, install it
    into a fresh user profile with Blender's own `extension install-file`, splash off."""
    import glob
    import sys
    setup = subprocess.run([TOOL, "setup"], capture_output=True, text=True, timeout=1800)
    if setup.returncode:
        raise RuntimeError(setup.stderr[-2000:])
    shutil.rmtree(dist, ignore_errors=True)
    build = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "build.py"), "--out", dist],
                           capture_output=True, text=True, timeout=900)
    if build.returncode:
        raise RuntimeError(build.stdout[-2000:] + build.stderr[-2000:])
    zip_path = glob.glob(os.path.join(dist, "petct_fusion-*.zip"))[0]
    shutil.rmtree(profile, ignore_errors=True)
    os.makedirs(profile)
    app = App(profile, zip_path)
    proc = app.run(["blender", "-b", "--factory-startup", "--command", "extension", "install-file",
                    "-r", "user_default", "-e", zip_path], timeout=600)
    if proc.returncode or "Installed" not in proc.stdout + proc.stderr:
        raise RuntimeError(proc.stdout[-2000:] + proc.stderr[-2000:])
    # The splash would cover the viewport on every start of this fresh profile.
    proc = app.run(["blender", "-b", "--python-expr",
                    "import bpy; bpy.context.preferences.view.show_splash = False; "
                    "bpy.context.preferences.use_preferences_save = False; bpy.ops.wm.save_userpref()"])
    if proc.returncode:
        raise RuntimeError(proc.stderr[-2000:])
    return app


def unavailable() -> str | None:
    if not os.path.isfile(TOOL):
        return f"the blender-app tool is missing ({TOOL})"
    if os.geteuid() != 0:
        return "blender-app needs root (chroot and mounts)"
    return None


def read_png(path: str):
    import imageio.v3 as iio
    import numpy as np
    return np.asarray(iio.imread(path))[..., :3].astype(np.float64) / 255.0


def crop(image, rect):
    x, y, w, h = rect
    return image[y:y + h, x:x + w]


def shared(*parts) -> str:
    path = os.path.join(SHARED_DATA, *parts)
    if not os.path.exists(path):
        if IN_CI:
            pytest.fail(f"shared data missing: {path}")
        pytest.skip(f"shared data missing: {path}")
    return path


def display_decoder(result: dict):
    """A function from screenshot values (0-1) to linear values, from the calibration ramp
    the app script drew (driver.calibrate_display): monotone interpolation per channel."""
    import numpy as np
    cal = result["calibration"]
    img = read_png(result["screenshots"][cal["screenshot"]]["path"])
    shown = np.array([img[y, x].mean() for x, y in cal["points"]])
    linear = np.array(cal["values"])
    shown = np.maximum.accumulate(shown)          # monotone (8-bit plateaus at the dark end)
    keep = np.r_[True, np.diff(shown) > 0]

    def decode(values):
        return np.interp(values, shown[keep], linear[keep])
    return decode, shown


def viewport_linear(result: dict, margin: int = 0):
    """name -> that screenshot's viewport rectangle decoded to linear RGB (display_decoder),
    `margin` pixels on each side left out (the region's corner widgets)."""
    decode, _ = display_decoder(result)

    def linear(name):
        shot = result["screenshots"][name]
        image = decode(crop(read_png(shot["path"]), shot["viewport"]))
        return image[margin:-margin, margin:-margin] if margin else image
    return linear


def offscreen_over_background(result: dict, name: str, margin: int = 0):
    """driver.preview_case's offscreen preview of `name` composited over that case's background
    screenshot: what the viewport should show, in linear RGB."""
    import numpy as np
    rgba = np.load(result["offscreen"][name])
    if margin:
        rgba = rgba[margin:-margin, margin:-margin]
    background = result["linear"](f"{name}_background")
    return np.clip(rgba[..., :3] + (1.0 - rgba[..., 3:4]) * background, 0.0, 1.0)
