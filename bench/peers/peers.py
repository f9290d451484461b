#!/usr/bin/env python3
"""Benchmark derom against the tools a user would pick instead.

For each dataset variant (a DEM dataset at its full sample count, and an evenly spaced
subsample), this script

1. reads the `derom export --format csv` folder (samples.csv, mesh.json);
2. rebuilds derom's targets exactly as `rom/src/cv.rs` does (see `targets()`);
3. runs derom itself (`derom tradeoff DATASET --variance 0.95 --grouping per-component
   --inputs paper --json`) on the same samples, on this machine, as derom's row;
4. checks the rebuilt pipeline against derom (components kept by the 95 % PCA on all samples
   and the target-only ratio PMSE_raw / PMSE_mean = SS_about_mean / SS_raw per quantity);
5. runs every peer in a subprocess under a wall-time limit: one fit on all samples plus the
   single full-field prediction timing, then the 10-fold cross-validation on the exported
   `fold` column (each fold refits the whole pipeline on its training rows);
6. scores the peers' held-out predictions with derom's PMSE about the mean and prints the
   table with the ratios peer / derom and the targets.

Peers (settings chosen the way a careful user would, all on inputs "paper" =
(rpm, time since change), scaled to [0, 1] by the training range):

- `smt-podi`: SMT `PODI` (global POD with tol = 0.95, i.e. 95 % of the variance) per velocity
  component, each POD coefficient by SMT `KRG` with poly="constant" (ordinary Kriging),
  corr="squar_exp", theta0=[1e-2, 1e-2], eval_noise=True (estimated nugget: DEM cell averages
  are noisy), hyper_opt="TNC", n_start=5 restarts; the RSD by the same KRG.
- `sklearn-gpr`: sklearn `PCA(n_components=0.95, svd_solver="full")` per component, then one
  `GaussianProcessRegressor` per component on all its scores (multi-output: one shared
  kernel per component, as derom's per-component grouping),
  kernel = ConstantKernel(1) * RBF(length_scale=[0.3, 0.3], bounds (1e-3, 1e2))
  + WhiteKernel(1e-2, bounds (1e-8, 1e1)), normalize_y=True, n_restarts_optimizer=3,
  random_state=0; the RSD by its own GPR with the same kernel.
- `pykrige-ok`: numpy SVD PCA with derom's 95 % rule per component, then one PyKrige
  `OrdinaryKriging` per PC score (and one for the RSD), variogram_model="spherical" fitted by
  PyKrige (nlags=20, weight=True), exact_values=False (nugget filtered, like derom),
  backend "vectorized".

Usage: see bench/peers/README.md (normally through bench/peers/run.sh).
"""

from __future__ import annotations

import argparse
import datetime
import gzip
import io
import json
import math
import os
import platform
import shutil
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
TOOLS = ["smt-podi", "sklearn-gpr", "pykrige-ok"]
QUANTITIES = ["u_x", "u_y", "u_z", "RSD-Kriging"]
SAVGOL_WINDOW, SAVGOL_ORDER = 7, 2
ACTIVE_FRACTION = 0.5
VARIANCE = 0.95


# --------------------------------------------------------------------------------------
# Reading the export
# --------------------------------------------------------------------------------------


def load_export(folder: Path) -> dict:
    """samples.csv + mesh.json of `derom export` as arrays.

    Velocities are stored as f32 in the dataset and printed in their shortest f32 form;
    they are parsed and rounded back to f32, then widened to f64, as derom does.
    """
    meta = json.loads((folder / "mesh.json").read_text())
    text = (folder / "samples.csv").read_text()
    head, _, body = text.partition("\n")
    cols = head.split(",")
    assert cols[:9] == ["sample", "campaign", "segment", "t_s", "rpm", "prev_rpm",
                        "t_since_change_s", "rsd", "fold"], cols[:9]
    # The only field that may be empty is rsd (column 8 of 9 fixed ones).
    body = body.replace(",,", ",nan,")
    a = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2)
    n_cells = meta["n_cells"]
    assert a.shape[1] == 9 + 4 * n_cells, (a.shape, n_cells)
    cells = a[:, 9:].reshape(a.shape[0], n_cells, 4)
    u = np.stack([cells[:, :, 1 + k].astype(np.float32).astype(np.float64) for k in range(3)])
    return {
        "name": meta["dataset"],
        "n_samples": a.shape[0],
        "n_cells": n_cells,
        "segment": a[:, 2].astype(np.int64),
        "t": a[:, 3],
        "rpm": a[:, 4],
        "prev_rpm": a[:, 5],
        "tsc": a[:, 6],
        "rsd": a[:, 7],
        "fold": a[:, 8].astype(np.int64),
        "n": np.rint(cells[:, :, 0]).astype(np.int64),
        "u": u,
        "mask_min": int(meta["mask_min_particles"]),
        "rsd_min": int(meta["rsd_min_particles"]),
    }


def save_npz(d: dict, path: Path) -> None:
    np.savez(path, **{k: np.asarray(v) for k, v in d.items()})


def load_npz(path: Path) -> dict:
    z = np.load(path, allow_pickle=False)
    d = {k: z[k] for k in z.files}
    for k in ("n_samples", "n_cells", "mask_min", "rsd_min"):
        d[k] = int(d[k])
    d["name"] = str(d["name"])
    return d


# --------------------------------------------------------------------------------------
# derom's pipeline, rebuilt (rom/src/savgol.rs, rom/src/model.rs, rom/src/pca.rs, cv.rs)
# --------------------------------------------------------------------------------------


def savgol_weight_matrix(times: np.ndarray, window=SAVGOL_WINDOW, order=SAVGOL_ORDER) -> np.ndarray:
    """derom's Savitzky-Golay weights for one series as a matrix W (y_s = W y).

    As rom/src/savgol.rs: the window is never shrunk or padded (near an edge the same `m`
    nearest samples are used and the polynomial evaluated at the edge point = SciPy's
    mode="interp"); a series shorter than the window uses all its samples with the order
    lowered to len-1 if needed (so a 5-sample segment gets a quadratic through all 5, a
    2-sample one is left unchanged); weights come from the actual times (uneven spacing
    after a subsample or a CV split), with times centred on the point and scaled by the
    window's half-width.
    """
    n = len(times)
    m = min(window, n)
    order = min(order, m - 1)
    half = m // 2
    w = np.zeros((n, n))
    e0 = np.zeros(order + 1)
    e0[0] = 1.0
    for i in range(n):
        first = min(max(i - half, 0), n - m)
        x = times[first:first + m] - times[i]
        scale = max(np.abs(x).max(), sys.float_info.min)
        x = x / scale
        a = np.vander(x, order + 1, increasing=True)
        g = np.linalg.solve(a.T @ a, e0)
        w[i, first:first + m] = a @ g
    return w


def smooth_within_segments(d: dict, rows: np.ndarray, zs: list[np.ndarray]) -> None:
    """Smooth the rows (in `rows` order) of every matrix in zs within constant-rpm runs."""
    seg = d["segment"][rows]
    start = 0
    n = len(rows)
    while start < n:
        end = start + 1
        while end < n and seg[end] == seg[start]:
            end += 1
        w = savgol_weight_matrix(d["t"][rows[start:end]])
        for z in zs:
            z[start:end] = w @ z[start:end]
        start = end


def active_cells(d: dict, rows: np.ndarray, fraction: float) -> np.ndarray:
    cnt = (d["n"][rows] >= d["mask_min"]).sum(axis=0)
    need = max(math.ceil(fraction * len(rows)), 1)
    return np.nonzero(cnt >= need)[0]


def training_state(d: dict, rows: np.ndarray, fraction: float = ACTIVE_FRACTION):
    """(active cells, [Z_x, Z_y, Z_z]) as rom::model::training_state: active cells, masked
    entries imputed by the cell's unmasked mean over `rows`, then smoothed per segment."""
    active = active_cells(d, rows, fraction)
    unm = d["n"][rows][:, active] >= d["mask_min"]
    k = unm.sum(axis=0)
    zs = []
    for c in range(3):
        m = d["u"][c][rows][:, active].copy()
        s = np.where(unm, m, 0.0).sum(axis=0)
        mean = np.where(k > 0, s / np.maximum(k, 1), 0.0)
        m = np.where(unm, m, mean[None, :])
        zs.append(m)
    smooth_within_segments(d, rows, zs)
    return active, zs


class NumpyPca:
    """rom/src/pca.rs: centre, thin SVD, keep the fewest components reaching `variance`."""

    def __init__(self, z: np.ndarray, variance: float = VARIANCE):
        self.mean = z.mean(axis=0)
        _, s, vt = np.linalg.svd(z - self.mean, full_matrices=False)
        total = (s * s).sum()
        expl = s * s / total if total > 0 else np.zeros_like(s)
        cum = np.cumsum(expl)
        k = int(np.searchsorted(cum >= variance - 1e-12, True) + 1)
        self.k = min(k, len(s))
        self.p = vt[: self.k].T

    def transform(self, z):
        return (z - self.mean) @ self.p

    def inverse(self, t):
        return t @ self.p.T + self.mean


def inputs_paper(d: dict, rows) -> np.ndarray:
    return np.column_stack([d["rpm"][rows], d["tsc"][rows]])


def targets(d: dict) -> dict:
    """What rom/src/cv.rs scores against.

    Velocity targets: training_state over ALL samples with an active fraction of
    f64::MIN_POSITIVE (every cell with at least one unmasked sample; imputed by its
    all-sample mean; smoothed per segment). Scored entries: the cells active by the 50 %
    rule over all samples, in the samples where the cell is unmasked. RSD targets: the raw
    Eq. 8 values (samples where it is defined)."""
    all_rows = np.arange(d["n_samples"])
    tact, tz = training_state(d, all_rows, sys.float_info.min)
    scored = active_cells(d, all_rows, ACTIVE_FRACTION)
    col = {c: j for j, c in enumerate(tact)}
    sc = np.array([col[c] for c in scored])
    mask = d["n"][:, scored] >= d["mask_min"]  # N x n_scored
    z = [tz[c][:, sc] for c in range(3)]  # N x n_scored targets
    return {"scored": scored, "mask": mask, "z": z, "rsd": d["rsd"]}


def pmse_velocity(tg: dict, pred: list[np.ndarray]) -> list[dict]:
    """PMSE about the mean and raw, per component; pred[c] is N x n_cells (inactive = 0)."""
    out = []
    m = tg["mask"]
    for c in range(3):
        z = tg["z"][c]
        p = pred[c][:, tg["scored"]]
        e = np.where(m, z - p, 0.0)
        sse = float((e * e).sum())
        cnt = m.sum(axis=0)
        mean = np.where(m, z, 0.0).sum(axis=0) / np.maximum(cnt, 1)
        ss_mean = float((np.where(m, z - mean[None, :], 0.0) ** 2).sum())
        ss_raw = float((np.where(m, z, 0.0) ** 2).sum())
        out.append({"pmse_mean_pct": 100 * sse / ss_mean, "pmse_raw_pct": 100 * sse / ss_raw,
                    "ss_mean": ss_mean, "ss_raw": ss_raw, "n": int(m.sum())})
    return out


def pmse_rsd(y: np.ndarray, p: np.ndarray) -> dict:
    ok = ~np.isnan(y) & ~np.isnan(p)
    y, p = y[ok], p[ok]
    sse = float(((y - p) ** 2).sum())
    ss_mean = float(((y - y.mean()) ** 2).sum())
    ss_raw = float((y * y).sum())
    return {"pmse_mean_pct": 100 * sse / ss_mean, "pmse_raw_pct": 100 * sse / ss_raw,
            "ss_mean": ss_mean, "ss_raw": ss_raw, "n": int(ok.sum())}


# --------------------------------------------------------------------------------------
# Peers
# --------------------------------------------------------------------------------------


class Scaler:
    def __init__(self, x):
        self.lo = x.min(axis=0)
        span = x.max(axis=0) - self.lo
        self.span = np.where(span > 0, span, 1.0)

    def __call__(self, x):
        return (x - self.lo) / self.span


class SmtPodi:
    name = "smt-podi"

    @staticmethod
    def preload():
        import smt.applications  # noqa: F401  (imports are not timed)
        import smt.surrogate_models  # noqa: F401

    @staticmethod
    def krg_options():
        return {"poly": "constant", "corr": "squar_exp", "theta0": [1e-2, 1e-2],
                "eval_noise": True, "hyper_opt": "TNC", "n_start": 5, "print_global": False}

    def fit_component(self, x, z):
        from smt.applications import PODI
        podi = PODI()
        podi.compute_pod(np.ascontiguousarray(z.T), pod_type="global", tol=VARIANCE, seed=0)
        podi.set_interp_options("KRG", [self.krg_options()])
        podi.set_training_values(x)
        podi.train()
        return podi

    def n_components(self, m):
        return int(m.get_n_modes())

    def predict_component(self, m, xq):
        return m.predict_values(xq).T

    def fit_scalar(self, x, y):
        from smt.surrogate_models import KRG
        k = KRG(**self.krg_options())
        k.set_training_values(x, y)
        k.train()
        return k

    def predict_scalar(self, m, xq):
        return m.predict_values(xq)[:, 0]


class SklearnGpr:
    name = "sklearn-gpr"

    @staticmethod
    def preload():
        import sklearn.decomposition  # noqa: F401
        import sklearn.gaussian_process  # noqa: F401

    @staticmethod
    def gpr():
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
        kernel = (ConstantKernel(1.0, (1e-3, 1e3))
                  * RBF(length_scale=[0.3, 0.3], length_scale_bounds=(1e-3, 1e2))
                  + WhiteKernel(1e-2, (1e-8, 1e1)))
        return GaussianProcessRegressor(kernel=kernel, normalize_y=True,
                                        n_restarts_optimizer=3, random_state=0)

    def fit_component(self, x, z):
        from sklearn.decomposition import PCA
        pca = PCA(n_components=VARIANCE, svd_solver="full").fit(z)
        t = pca.transform(z)
        g = self.gpr().fit(x, t)
        return (pca, g)

    def n_components(self, m):
        return int(m[0].n_components_)

    def predict_component(self, m, xq):
        pca, g = m
        t = g.predict(xq)
        if t.ndim == 1:
            t = t[:, None]
        return pca.inverse_transform(t)

    def fit_scalar(self, x, y):
        return self.gpr().fit(x, y)

    def predict_scalar(self, m, xq):
        return m.predict(xq)


class PyKrigeOk:
    name = "pykrige-ok"

    @staticmethod
    def preload():
        import pykrige.ok  # noqa: F401

    @staticmethod
    def ok(x, y):
        from pykrige.ok import OrdinaryKriging
        return OrdinaryKriging(x[:, 0], x[:, 1], y, variogram_model="spherical", nlags=20,
                               weight=True, exact_values=False, verbose=False,
                               enable_plotting=False)

    def fit_component(self, x, z):
        pca = NumpyPca(z)
        t = pca.transform(z)
        return (pca, [self.ok(x, t[:, a]) for a in range(pca.k)])

    def n_components(self, m):
        return int(m[0].k)

    def predict_component(self, m, xq):
        pca, oks = m
        t = np.column_stack([np.asarray(k.execute("points", xq[:, 0], xq[:, 1],
                                                  backend="vectorized")[0]) for k in oks])
        return pca.inverse(t)

    def fit_scalar(self, x, y):
        return self.ok(x, y)

    def predict_scalar(self, m, xq):
        return np.asarray(m.execute("points", xq[:, 0], xq[:, 1], backend="vectorized")[0])


PEERS = {"smt-podi": SmtPodi, "sklearn-gpr": SklearnGpr, "pykrige-ok": PyKrigeOk}


def fit_pipeline(tool, d: dict, rows: np.ndarray):
    """The whole peer pipeline on the training rows: state, per-component PCA + surrogate,
    RSD surrogate. Returns a model dict."""
    active, zs = training_state(d, rows)
    x_raw = inputs_paper(d, rows)
    sc = Scaler(x_raw)
    x = sc(x_raw)
    comps = [tool.fit_component(x, zs[c]) for c in range(3)]
    rsd = d["rsd"][rows]
    ok = ~np.isnan(rsd)
    rsd_m = tool.fit_scalar(x[ok], rsd[ok]) if ok.sum() >= 3 else None
    return {"active": active, "scaler": sc, "comps": comps, "rsd": rsd_m}


def predict_fields(tool, model, d: dict, xq_raw: np.ndarray) -> np.ndarray:
    """3 x nq x n_cells fields (inactive cells 0)."""
    xq = model["scaler"](xq_raw)
    out = np.zeros((3, len(xq), d["n_cells"]))
    for c in range(3):
        out[c][:, model["active"]] = tool.predict_component(model["comps"][c], xq)
    return out


def worker(args) -> None:
    """Subprocess entry: `--task fit` (one fit on all samples + prediction timing) or
    `--task cv` (the 10 folds, one after another, each saved when done)."""
    warnings.filterwarnings("ignore")
    d = load_npz(Path(args.data))
    tool = PEERS[args.tool]()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    all_rows = np.arange(d["n_samples"])
    tool.preload()
    if args.task == "fit":
        t0 = time.perf_counter()
        model = fit_pipeline(tool, d, all_rows)
        fit_s = time.perf_counter() - t0
        comps = [tool.n_components(m) for m in model["comps"]]
        res = {"fit_s": fit_s, "components": comps, "predict_us": []}
        (out / "fit.json").write_text(json.dumps(res))
        # Single full-field predictions (all scores + reconstruction), cycling through the
        # samples' inputs as derom tradeoff does; capped in count and time, saved after each
        # one (the first is a warm-up, dropped from the median once three are timed).
        xq = inputs_paper(d, all_rows)
        t_start = time.perf_counter()
        for k in range(args.n_predict + 1):
            q = xq[(k * 37) % len(xq)][None, :]
            t = time.perf_counter()
            predict_fields(tool, model, d, q)
            res["predict_us"].append(1e6 * (time.perf_counter() - t))
            (out / "fit.json").write_text(json.dumps(res))
            if time.perf_counter() - t_start > args.predict_cap_s:
                break
        return
    # CV: folds one after another; stop once the limit is spent.
    folds = d["fold"]
    k = int(folds.max()) + 1
    total = 0.0
    done = 0
    for f in range(k):
        train = all_rows[folds != f]
        test = all_rows[folds == f]
        t0 = time.perf_counter()
        model = fit_pipeline(tool, d, train)
        fields = predict_fields(tool, model, d, inputs_paper(d, test))
        rsd_p = (tool.predict_scalar(model["rsd"], model["scaler"](inputs_paper(d, test)))
                 if model["rsd"] is not None else np.full(len(test), np.nan))
        dt = time.perf_counter() - t0
        total += dt
        done += 1
        np.savez(out / f"fold{f}.npz", test=test, fields=fields.astype(np.float64),
                 rsd=np.asarray(rsd_p, dtype=np.float64), seconds=dt)
        if total > args.limit_s and done < k:
            break
    (out / "cv.json").write_text(json.dumps({"cv_s": total, "folds": k, "done": done}))


# --------------------------------------------------------------------------------------
# Orchestration
# --------------------------------------------------------------------------------------


def start_worker(cmd, log_path: Path):
    log = open(log_path, "w")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True), log


def stop_worker(p) -> None:
    if p.poll() is None:
        os.killpg(p.pid, 9)
        p.wait()


def wait_until(p, pred, deadline) -> bool:
    """Poll until pred() holds, the process ends, or the deadline passes; True if pred()."""
    while time.perf_counter() < deadline:
        if pred():
            return True
        if p.poll() is not None:
            return pred()
        time.sleep(0.05)
    return pred()


def write_subsample_drds(src: Path, dst: Path, idx: np.ndarray, name: str) -> None:
    """Write a .drds holding the samples `idx` of `src` (dem/src/dataset.rs format v1):
    the same header (campaigns, mesh, thresholds) with the chosen samples, their cell
    records, and all exit records unchanged."""
    raw = src.read_bytes()
    assert raw[:8] == b"DEROMDS\n" and struct.unpack("<I", raw[8:12])[0] == 1
    body = gzip.decompress(raw[12:])
    (hlen,) = struct.unpack("<Q", body[:8])
    header = json.loads(body[8:8 + hlen])
    n_s = len(header["samples"])
    mesh = header["mesh"]
    n_c = mesh["nx"] * mesh["ny"] * mesh["nz"]
    rec0 = 8 + hlen
    recs = np.frombuffer(body, dtype=np.uint8, count=n_s * n_c * 32, offset=rec0)
    recs = recs.reshape(n_s, n_c * 32)[idx]
    exits = body[rec0 + n_s * n_c * 32:]
    header["samples"] = [header["samples"][i] for i in idx]
    header["name"] = name
    hj = json.dumps(header, separators=(",", ":")).encode()
    payload = struct.pack("<Q", len(hj)) + hj + recs.tobytes() + exits
    dst.write_bytes(b"DEROMDS\n" + struct.pack("<I", 1) + gzip.compress(payload, 6))


def derom_row(derom: str, drds: Path, work: Path) -> dict:
    cmd = [derom, "tradeoff", str(drds), "--variance", "0.95", "--grouping", "per-component",
           "--inputs", "paper", "--json", "-o", str(work / "tradeoff")]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    obj = json.loads(r.stdout)
    row = obj["rows"][0]
    return {"fit_s": row["fit_time_s"], "cv_s": row["cv_time_s"],
            "predict_us": row["predict_field_median_us"], "components": row["components"],
            "pmse": {q: row["pmse"][q] for q in QUANTITIES}, "wall_s": wall,
            "samples": obj["samples"], "threads": obj["threads"]}


def check_pipeline(d: dict, tg: dict, der: dict) -> dict:
    """Rebuilt pipeline against derom: PCA components on all samples, and the target-only
    ratio SS_about_mean / SS_raw (= derom's PMSE_raw / PMSE_mean) per quantity."""
    _, zs = training_state(d, np.arange(d["n_samples"]))
    comps = [NumpyPca(z).k for z in zs]
    zero = [np.zeros((d["n_samples"], d["n_cells"]))] * 3
    vel = pmse_velocity(tg, zero)
    rsd = pmse_rsd(tg["rsd"], np.zeros_like(tg["rsd"]))
    ratios = {}
    worst = 0.0
    for q, st in zip(QUANTITIES, vel + [rsd]):
        mine = st["ss_mean"] / st["ss_raw"]
        p = der["pmse"][q]
        theirs = p["pmse_raw_pct"] / p["pmse_mean_pct"]
        rel = abs(mine - theirs) / theirs
        worst = max(worst, rel)
        ratios[q] = {"rebuilt": mine, "derom": theirs, "rel_diff": rel}
    ok = comps == list(der["components"]) and worst < 1e-9
    return {"ok": ok, "components_rebuilt": comps, "components_derom": der["components"],
            "ss_ratio": ratios, "worst_rel_diff": worst}


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_peer(tool: str, npz: Path, work: Path, limit: float, args, d: dict, tg: dict) -> dict:
    """One fit on all samples (+ prediction timing), then the CV, each in a subprocess.

    Limits: the fit must end within `limit` s (interpreter start and imports get
    `args.slack_s` more); the prediction timing then gets `predict_cap_s` (+ slack); the
    CV's folds together get `limit` s (+ slack). A fit over the limit skips the CV (ten
    fits on 90 % of the samples cannot take less) and is reported as "> limit"."""
    res: dict = {"tool": tool}
    base = [sys.executable, str(Path(__file__).resolve()), "worker", "--tool", tool,
            "--data", str(npz), "--limit-s", str(limit)]
    fdir, cdir = work / tool / "fit", work / tool / "cv"
    for p in (fdir, cdir):
        shutil.rmtree(p, ignore_errors=True)
    fj, cj = fdir / "fit.json", cdir / "cv.json"
    log_fit = work / f"{tool}-fit.log"
    p, log = start_worker(base + ["--task", "fit", "--out", str(fdir), "--n-predict",
                                  str(args.n_predict), "--predict-cap-s",
                                  str(args.predict_cap_s)], log_fit)
    t0 = time.perf_counter()
    have_fit = wait_until(p, fj.exists, t0 + limit + args.slack_s)
    if have_fit:
        wait_until(p, lambda: p.poll() is not None,
                   time.perf_counter() + args.predict_cap_s + args.slack_s)
    stop_worker(p)
    log.close()
    fit = read_json(fj)
    if fit is None or fit["fit_s"] > limit:
        if fit is None and p.returncode not in (0, -9):
            tail = log_fit.read_text()[-300:].strip().replace("\n", " | ")
            res["fit"] = f"failed (rc {p.returncode}: {tail})"
        else:
            res["fit"] = f"> {limit:.0f} s"
        res["cv"] = f"> {limit:.0f} s (not run: one fit on all samples already took longer)"
        return res
    res["fit_s"] = fit["fit_s"]
    res["components"] = fit["components"]
    us = fit["predict_us"]
    if len(us) >= 3:
        us = us[1:]
    res["predict_us"] = float(np.median(us)) if us else None
    res["predictions_timed"] = len(us)
    if not us:
        res["predict"] = (f"> {args.predict_cap_s + args.slack_s:.0f} s "
                          "(no single prediction finished)")
    if args.fit_only:
        res["cv"] = "not run (--fit-only)"
        return res
    log_cv = work / f"{tool}-cv.log"
    p, log = start_worker(base + ["--task", "cv", "--out", str(cdir)], log_cv)
    wait_until(p, lambda: p.poll() is not None, time.perf_counter() + limit + args.slack_s)
    stop_worker(p)
    log.close()
    k = int(d["fold"].max()) + 1
    cv = read_json(cj)
    done = sorted(cdir.glob("fold*.npz")) if cdir.exists() else []
    if cv is None or cv["done"] < k or cv["cv_s"] > limit:
        if cv is None and p.returncode not in (0, -9):
            tail = log_cv.read_text()[-300:].strip().replace("\n", " | ")
            res["cv"] = f"failed (rc {p.returncode}: {tail})"
        else:
            res["cv"] = f"> {limit:.0f} s ({len(done)}/{k} folds done)"
        return res
    res["cv_s"] = cv["cv_s"]
    pred = [np.zeros((d["n_samples"], d["n_cells"])) for _ in range(3)]
    rsd_p = np.full(d["n_samples"], np.nan)
    for f in done:
        z = np.load(f)
        for c in range(3):
            pred[c][z["test"]] = z["fields"][c]
        rsd_p[z["test"]] = z["rsd"]
    vel = pmse_velocity(tg, pred)
    res["pmse"] = {q: st for q, st in zip(QUANTITIES[:3], vel)}
    res["pmse"]["RSD-Kriging"] = pmse_rsd(tg["rsd"], rsd_p)
    return res


def lower_bound(x: float) -> str:
    """A ratio known only from below, rounded down (never up)."""
    return f"{math.floor(x * 10) / 10:.1f}" if x < 10 else f"{math.floor(x)}"


def fmt_s(v):
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def table(variant: dict) -> str:
    der = variant["derom"]
    lines = []
    lines.append(f"#### {variant['label']} ({variant['samples']} samples x "
                 f"{variant['cells']} cells, limit {variant['limit_s']:.0f} s per tool)")
    lines.append("")
    lines.append("| tool | components x/y/z | fit (s) | 10-fold CV (s) | CV / derom | "
                 "field predict (µs) | predict / derom | PMSE u_x | u_y | u_z | RSD-Kriging |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")

    def pm(r, q):
        return r["pmse"][q]["pmse_mean_pct"] if "pmse" in r else None

    def cell(v, ref=None):
        if v is None:
            return "n/a"
        s = f"{v:.3g}" if v < 1e4 else f"{v:.3e}"
        if ref:
            s += f" ({v / ref:.2f}x)"
        return s

    lines.append("| derom | " + "/".join(map(str, der["components"])) +
                 f" | {der['fit_s']:.3g} | {der['cv_s']:.3g} | 1 | {der['predict_us']:.3g} | 1 | " +
                 " | ".join(f"{der['pmse'][q]['pmse_mean_pct']:.3g}" for q in QUANTITIES) + " |")
    for r in variant["peers"]:
        comps = "/".join(map(str, r["components"])) if "components" in r else "n/a"
        fit = fmt_s(r["fit_s"]) if "fit_s" in r else r.get("fit", "n/a")
        if "cv_s" in r:
            cv, cvr = f"{r['cv_s']:.3g}", f"{r['cv_s'] / der['cv_s']:.1f}"
        else:
            cv, cvr = r.get("cv", "n/a"), f"> {lower_bound(variant['limit_s'] / der['cv_s'])}" \
                if str(r.get("cv", "")).startswith(">") else "n/a"
        if r.get("predict_us"):
            pr, prr = f"{r['predict_us']:.3g}", f"{r['predict_us'] / der['predict_us']:.0f}"
        else:
            pr, prr = r.get("predict", "n/a"), "n/a"
            if pr.startswith(">"):
                prr = f"> {lower_bound(float(pr.split()[1]) * 1e6 / der['predict_us'])}"
        pms = [cell(pm(r, q), der["pmse"][q]["pmse_mean_pct"]) if "pmse" in r else "n/a"
               for q in QUANTITIES]
        lines.append(f"| {r['tool']} | {comps} | {fit} | {cv} | {cvr} | {pr} | {prr} | " +
                     " | ".join(pms) + " |")
    lines.append("")
    t = variant["targets"]
    lines.append(f"Targets: CV >= 20x faster than the fastest finishing peer: {t['cv']}; "
                 f"field prediction >= 50x faster than the fastest peer: {t['predict']}; "
                 f"PMSE equal or lower on every quantity: {t['pmse']}.")
    c = variant["check"]
    la, lb = variant.get("loadavg_start"), variant.get("loadavg_end")
    if la and lb:
        lines.append(f"1-minute load average (2 cores, shared): {la[0]:.1f} at the start, "
                     f"{lb[0]:.1f} at the end.")
    lines.append(f"Pipeline check against derom: {'PASS' if c['ok'] else 'FAIL'} "
                 f"(components rebuilt {c['components_rebuilt']} vs derom "
                 f"{c['components_derom']}; SS_mean/SS_raw worst relative difference "
                 f"{c['worst_rel_diff']:.1e}).")
    return "\n".join(lines)


def judge(variant: dict) -> dict:
    der = variant["derom"]
    peers = variant["peers"]
    cvs = [(r["cv_s"], r["tool"]) for r in peers if "cv_s" in r]
    if cvs:
        best, who = min(cvs)
        ratio = best / der["cv_s"]
        cv = (f"{'met' if ratio >= 20 else 'MISSED'} ({ratio:.1f}x vs {who})")
    else:
        lim = variant["limit_s"]
        cv = f"no peer finished within {lim:.0f} s (> {lower_bound(lim / der['cv_s'])}x)"
    prs = [(r["predict_us"], r["tool"]) for r in peers if r.get("predict_us")]
    if prs:
        best, who = min(prs)
        ratio = best / der["predict_us"]
        pr = f"{'met' if ratio >= 50 else 'MISSED'} ({ratio:.0f}x vs {who})"
    else:
        lb = [r["predict"] for r in peers if str(r.get("predict", "")).startswith(">")]
        pr = ("no peer prediction finished" + (f" ({'; '.join(lb)})" if lb else "")
              if lb else "no peer prediction timed")
    worse = []
    if not any("pmse" in r for r in peers):
        return {"cv": cv, "predict": pr, "pmse": "not tested (no peer finished its CV)"}
    for r in peers:
        if "pmse" not in r:
            continue
        for q in QUANTITIES:
            a, b = der["pmse"][q]["pmse_mean_pct"], r["pmse"][q]["pmse_mean_pct"]
            if a > b:
                worse.append(f"{q} vs {r['tool']}: {a:.3g} % > {b:.3g} %")
    pm = "met" if not worse else "MISSED (" + "; ".join(worse) + ")"
    return {"cv": cv, "predict": pr, "pmse": pm}


def selftest_savgol() -> None:
    """derom's weights equal SciPy's savgol_filter(mode="interp") on an evenly spaced series."""
    from scipy.signal import savgol_filter
    rng = np.random.default_rng(0)
    t = 0.1 * np.arange(25)
    y = rng.normal(size=25)
    a = savgol_weight_matrix(t) @ y
    b = savgol_filter(y, SAVGOL_WINDOW, SAVGOL_ORDER, mode="interp")
    assert np.allclose(a, b, atol=1e-12), np.abs(a - b).max()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd")
    w = sub.add_parser("worker")
    w.add_argument("--tool", required=True, choices=TOOLS)
    w.add_argument("--data", required=True)
    w.add_argument("--task", required=True, choices=["fit", "cv"])
    w.add_argument("--out", required=True)
    w.add_argument("--n-predict", type=int, default=200)
    w.add_argument("--predict-cap-s", type=float, default=20.0)
    w.add_argument("--limit-s", type=float, default=120.0)
    b = sub.add_parser("bench")
    b.add_argument("--derom", default=str(ROOT / "target/release/derom"))
    b.add_argument("--export-dir", default=str(ROOT / "out/peers/export"),
                   help="folder with one `derom export` folder per dataset stem")
    b.add_argument("--work", default=str(ROOT / "out/peers"))
    b.add_argument("--quick", action="store_true")
    b.add_argument("--datasets", default="data/dem/periodic-case2.drds,data/dem/full-blender.drds")
    b.add_argument("--tools", default=",".join(TOOLS))
    b.add_argument("--limit-s", type=float, default=None,
                   help="wall limit per tool per task (default 120 s, 5 s with --quick)")
    b.add_argument("--variants", choices=["both", "all", "sub"], default="both",
                   help="full mode: all samples, the subsample, or both")
    b.add_argument("--tag", default=None,
                   help="results-TAG.json / table-TAG.md (default: the mode, quick or full)")
    b.add_argument("--fit-only", action="store_true",
                   help="only the one fit on all samples and the prediction timing")
    t = sub.add_parser("table", help="re-render the tables of a results JSON")
    t.add_argument("results")
    args = ap.parse_args(argv)
    if args.cmd == "worker":
        worker(args)
        return 0
    if args.cmd == "table":
        rep = json.loads(Path(args.results).read_text())
        print(f"mode {rep['mode']}, started {rep['started']}, versions {rep['versions']}\n")
        for v in rep["variants"]:
            v["targets"] = judge(v)
            print(table(v) + "\n")
        return 0
    if args.cmd != "bench":
        ap.print_help()
        return 2
    if args.quick:
        limit, sub_n, full, args.n_predict, args.predict_cap_s = 5.0, 100, False, 20, 1.0
        args.slack_s = 4.0
    else:
        limit, sub_n, full, args.n_predict, args.predict_cap_s = 120.0, 600, True, 200, 20.0
        args.slack_s = 15.0
    if args.limit_s:
        limit = args.limit_s
    selftest_savgol()
    work = Path(args.work) / (args.tag or ("quick" if args.quick else "full"))
    work.mkdir(parents=True, exist_ok=True)
    started = datetime.datetime.now().isoformat(timespec="seconds")
    tag = args.tag or ("quick" if args.quick else "full")
    report = {"started": started, "mode": "quick" if args.quick else "full", "tag": tag,
              "command": " ".join(sys.argv),
              "limit_s_per_tool_per_task": limit, "host": platform.node(),
              "cpus": os.cpu_count(), "python": platform.python_version(),
              "versions": versions(), "variants": []}
    for ds_path in args.datasets.split(","):
        ds_path = ROOT / ds_path if not os.path.isabs(ds_path) else Path(ds_path)
        stem = ds_path.stem
        exp_full = Path(args.export_dir) / stem
        dfull = load_export(exp_full)
        variants = []
        if full and args.variants in ("both", "all"):
            variants.append((f"{stem} (all samples)", ds_path, exp_full, f"{stem}-all"))
        n = dfull["n_samples"]
        idx = np.unique(np.rint(np.linspace(0, n - 1, min(sub_n, n))).astype(np.int64))
        vdir = work / f"{stem}-sub{len(idx)}"
        vdir.mkdir(parents=True, exist_ok=True)
        sub_drds = vdir / f"{stem}-sub{len(idx)}.drds"
        write_subsample_drds(ds_path, sub_drds, idx, f"{dfull['name']}-sub{len(idx)}")
        sub_exp = vdir / "export"
        subprocess.run([args.derom, "export", str(sub_drds), "--format", "csv", "-o",
                        str(sub_exp)], check=True, capture_output=True)
        if full and args.variants == "all":
            idx = None
        if idx is not None:
            variants.append((f"{stem}, evenly spaced subsample (every {n / len(idx):.2f}th sample)",
                         sub_drds, sub_exp, f"{stem}-sub{len(idx)}"))
        for label, drds, exp, vtag in variants:
            vwork = work / vtag
            vwork.mkdir(parents=True, exist_ok=True)
            d = dfull if exp == exp_full else load_export(exp)
            if exp != exp_full:
                # The subsample's segments must be the original ones, relabelled.
                orig = dfull["segment"][idx]
                same = np.all((np.diff(orig) != 0) == (np.diff(d["segment"]) != 0))
                if not same:
                    print(f"WARNING {vtag}: subsample segments differ from the original's")
            npz = vwork / "data.npz"
            save_npz(d, npz)
            tg = targets(d)
            print(f"== {label}: derom tradeoff ...", flush=True)
            der = derom_row(args.derom, drds, vwork)
            chk = check_pipeline(d, tg, der)
            print(f"   derom: fit {der['fit_s']:.3f} s, CV {der['cv_s']:.3f} s, predict "
                  f"{der['predict_us']:.1f} us; pipeline check "
                  f"{'PASS' if chk['ok'] else 'FAIL'} {chk['components_rebuilt']} vs "
                  f"{chk['components_derom']}, ss ratio rel diff {chk['worst_rel_diff']:.1e}",
                  flush=True)
            variant = {"label": label, "tag": vtag, "samples": d["n_samples"],
                       "cells": d["n_cells"], "limit_s": limit, "derom": der, "check": chk,
                       "folds": "exported `fold` column of derom export"
                       + ("" if exp == exp_full else
                          " of the subsample dataset (derom's 10-fold rule, seed 1, "
                          "applied to the subsample)"),
                       "peers": [], "loadavg_start": os.getloadavg()}
            for tool in args.tools.split(","):
                t0 = time.perf_counter()
                print(f"   {tool} ...", end="", flush=True)
                r = run_peer(tool, npz, vwork, limit, args, d, tg)
                r["wall_s"] = time.perf_counter() - t0
                variant["peers"].append(r)
                print(f" fit {r.get('fit_s', r.get('fit'))}, CV {r.get('cv_s', r.get('cv'))}, "
                      f"predict {r.get('predict_us')} us ({r['wall_s']:.0f} s)", flush=True)
            variant["loadavg_end"] = os.getloadavg()
            variant["targets"] = judge(variant)
            report["variants"].append(variant)
            out_json = Path(args.work) / f"results-{tag}.json"
            out_json.write_text(json.dumps(report, indent=1, default=float))
            print(table(variant), flush=True)
            print(flush=True)
    md = "\n\n".join(table(v) for v in report["variants"])
    (Path(args.work) / f"table-{tag}.md").write_text(md + "\n")
    ok = all(v["check"]["ok"] for v in report["variants"])
    print(f"wrote {Path(args.work) / ('results-' + tag + '.json')} and "
          f"table-{tag}.md; pipeline check {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


def versions() -> dict:
    from importlib.metadata import version
    return {p: version(p) for p in ["numpy", "scipy", "scikit-learn", "smt", "PyKrige"]}


if __name__ == "__main__":
    sys.exit(main())
