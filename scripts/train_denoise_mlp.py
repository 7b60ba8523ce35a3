"""Train the patch MLP denoiser (Burger et al. 2012, made small) and write its weights.

    python scripts/train_denoise_mlp.py [--minutes M] [--out addon/core/data/denoise_mlp.npz]

Offline only, and numpy only: the network is small enough (about 100k weights) that plain
numpy with hand-written backpropagation and Adam trains it in minutes on two cores, so no
deep-learning framework is needed even here (PyTorch's CPU wheel would have been allowed).
The extension runs the model in numpy too (core/denoise.py). Recipe:
- Clean images: scikit-image's bundled photographs (camera, moon, brick, grass, gravel, coins,
  text, page, and astronaut / coffee / chelsea in grey; see skimage.data's licence notes:
  public domain or CC0), axial CT slices of ibsi_sts002_petct (CC BY 3.0, TCIA Soft-tissue-Sarcoma;
  windowed -1000..1000 HU) and of vtkjs_lidc2_chest_ct (BSD-3-Clause vtk-js; LIDC-IDRI, CC BY 3.0).
  None of the benchmark's evaluation studies (ibsi_sts001, totalsegmentator_ct,
  ct_gantry_tilt_ge) is used.
- Each training patch (PATCH x PATCH) is a random crop, scaled to [0, 1] by its image's range,
  times a random contrast, log-uniform in [0.2, 10] (CT edges reach 80 noise sd); Gaussian noise of sd SIGMA_0 is added. Input: the noisy
  patch minus its mean; target: the clean patch minus the noisy patch's mean. A model for one
  noise sd: core/denoise.py rescales an image so that its noise is SIGMA_0, which the
  random contrast makes an image the model has seen.
- Network: PATCH^2 -> HIDDEN -> HIDDEN -> PATCH^2, ReLU, He initialisation, Adam (learning rate
  1e-3, then 3e-4 from 60% and 1e-4 from 85% of the time budget), MSE, batches of 512 fresh
  patches every step; weights stored as float16 (biases float32).
"""
import argparse
import gzip
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
PATCH = 8
HIDDEN = 256
SIGMA_0 = 0.1
CONTRAST_MIN, CONTRAST_MAX = 0.2, 10.0


def skimage_images():
    from skimage import color, data
    names = ["camera", "moon", "brick", "grass", "gravel", "coins", "text", "page"]
    imgs = [getattr(data, n)() for n in names]
    imgs += [color.rgb2gray(getattr(data, n)()) for n in ("astronaut", "coffee", "chelsea")]
    return [np.asarray(i, np.float32) for i in imgs]


def ibsi_sts002_slices():
    import pydicom
    folder = os.path.join(SHARED, "ibsi_sts002_petct", "CT", "image")
    out = []
    for name in sorted(os.listdir(folder))[::3]:
        ds = pydicom.dcmread(os.path.join(folder, name))
        hu = ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
        out.append(np.clip(hu, -1000, 1000).astype(np.float32))
    return out


def lidc_slices():
    folder = os.path.join(SHARED, "vtkjs_lidc2_chest_ct", "LIDC2.vti")
    meta = json.load(open(os.path.join(folder, "index.json")))
    dims = meta["extent"][1] + 1, meta["extent"][3] + 1, meta["extent"][5] + 1
    ref = meta["pointData"]["arrays"][0]["data"]["ref"]
    path = os.path.join(folder, ref["basepath"], ref["id"])
    raw = gzip.open(path + ".gz").read() if os.path.exists(path + ".gz") else open(path, "rb").read()
    vol = np.frombuffer(raw, np.uint8).reshape(dims[::-1])
    return [vol[k].astype(np.float32) for k in range(0, dims[2], 4)]


def sample_batch(images, rng, n):
    xs = np.empty((n, PATCH * PATCH), np.float32)
    for b in range(n):
        img = images[rng.integers(len(images))]
        i, j = rng.integers(img.shape[0] - PATCH), rng.integers(img.shape[1] - PATCH)
        xs[b] = img[i:i + PATCH, j:j + PATCH].ravel()
    # Contrast log-uniform over [CONTRAST_MIN, CONTRAST_MAX]: CT edges reach 80 noise sd
    # (air to tissue at 25 HU noise), far beyond what photographs hold at this noise level.
    contrast = np.exp(rng.uniform(np.log(CONTRAST_MIN), np.log(CONTRAST_MAX), (n, 1)))
    return xs * contrast.astype(np.float32)


class MLP:
    """Dense ReLU network with Adam, in numpy (float32)."""

    def __init__(self, sizes, rng):
        self.w = [(rng.standard_normal((a, b)) * np.sqrt(2.0 / a)).astype(np.float32)
                  for a, b in zip(sizes[:-1], sizes[1:])]
        self.b = [np.zeros(b, np.float32) for b in sizes[1:]]
        self.m = [np.zeros_like(p) for p in self.w + self.b]
        self.v = [np.zeros_like(p) for p in self.w + self.b]
        self.t = 0

    def forward(self, x):
        acts = [x]
        for n, (w, b) in enumerate(zip(self.w, self.b)):
            x = x @ w + b
            if n + 1 < len(self.w):
                x = np.maximum(x, 0.0)
            acts.append(x)
        return acts

    def step(self, x, y, lr):
        acts = self.forward(x)
        err = acts[-1] - y
        loss = float(np.mean(err ** 2))
        grad = 2.0 * err / err.size
        gw, gb = [None] * len(self.w), [None] * len(self.w)
        for n in reversed(range(len(self.w))):
            gw[n] = acts[n].T @ grad
            gb[n] = grad.sum(axis=0)
            if n:
                grad = (grad @ self.w[n].T) * (acts[n] > 0)
        self.t += 1
        params = self.w + self.b
        for i, (p, g) in enumerate(zip(params, gw + gb)):
            self.m[i] = 0.9 * self.m[i] + 0.1 * g
            self.v[i] = 0.999 * self.v[i] + 0.001 * g * g
            m_hat = self.m[i] / (1 - 0.9 ** self.t)
            v_hat = self.v[i] / (1 - 0.999 ** self.t)
            p -= (lr * m_hat / (np.sqrt(v_hat) + 1e-8)).astype(np.float32)
        return loss


def main():
    global PATCH
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=8.0)
    ap.add_argument("--patch", type=int, default=PATCH)
    ap.add_argument("--hidden", type=int, default=HIDDEN)
    ap.add_argument("--layers", type=int, default=2, help="hidden layers")
    ap.add_argument("--init", help="continue from these weights (an earlier run's .npz)")
    ap.add_argument("--lr", type=float, default=1e-3, help="first learning rate (then x0.3, x0.1)")
    ap.add_argument("--out", default=os.path.join(ROOT, "addon", "core", "data", "denoise_mlp.npz"))
    args = ap.parse_args()
    PATCH = args.patch
    rng = np.random.default_rng(0)
    sources = {"skimage": skimage_images(), "ibsi_sts002_ct": ibsi_sts002_slices(), "lidc2": lidc_slices()}
    images = []
    for imgs in sources.values():
        for img in imgs:
            lo, hi = float(img.min()), float(img.max())
            if hi > lo and min(img.shape) > 2 * PATCH:
                images.append((img - lo) / (hi - lo))
    print({k: len(v) for k, v in sources.items()}, file=sys.stderr)
    n = PATCH * PATCH
    model = MLP([n] + [args.hidden] * args.layers + [n], rng)
    previous_steps = 0
    if args.init:
        with np.load(args.init) as z:
            model.w = [z[f"w{i}"].astype(np.float32) for i in range(len(model.w))]
            model.b = [z[f"b{i}"].astype(np.float32) for i in range(len(model.b))]
            previous_steps = int(z["steps"])
    t0, step, batch, recent = time.time(), 0, 512, []
    deadline = t0 + 60 * args.minutes
    while time.time() < deadline:
        clean = sample_batch(images, rng, batch)
        noisy = clean + rng.normal(0, SIGMA_0, clean.shape).astype(np.float32)
        mean = noisy.mean(axis=1, keepdims=True)
        elapsed = (time.time() - t0) / (60 * args.minutes)
        lr = args.lr * (1.0 if elapsed < 0.6 else (0.3 if elapsed < 0.85 else 0.1))
        recent.append(model.step(noisy - mean, clean - mean, lr))
        step += 1
        if step % 1000 == 0:
            loss = float(np.mean(recent[-1000:]))
            print(f"step {step} loss {loss:.6f} ({10 * np.log10(SIGMA_0 ** 2 / loss):.2f} dB over the noise)",
                  file=sys.stderr)
    weights = {f"w{i}": w.astype(np.float16) for i, w in enumerate(model.w)}
    weights.update({f"b{i}": b.astype(np.float32) for i, b in enumerate(model.b)})
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    tmp = args.out + ".tmp.npz"
    np.savez_compressed(tmp, patch=PATCH, sigma_0=SIGMA_0, steps=previous_steps + step, **weights)
    os.replace(tmp, args.out)
    print(json.dumps({"out": args.out, "steps": previous_steps + step, "final_loss": float(np.mean(recent[-1000:])),
                      "minutes": round((time.time() - t0) / 60, 2)}))


if __name__ == "__main__":
    main()
