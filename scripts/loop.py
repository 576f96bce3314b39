#!/usr/bin/env python3
"""scripts/loop.sh's loop through pycolmap: the reconstruct -> remove -> reconstruct loop for pycolmap users.

    python scripts/loop.py --workspace W --iterations K [--mesh PATH] [--out L] [--dense auto|cuda|sparse|none]
                           [--threads N] [--hlr PATH] [-- HLR_RUN_ARGS...]

Round 0 is the original pass (SIFT, exhaustive matching, triangulation with W's poses, on W's images); round N
runs `hlr run` (a subprocess) on W's ORIGINAL images with round N-1's model and mesh, then the same pass on its
cleaned images, and where pycolmap has CUDA (`pycolmap.has_cuda`; --dense auto, the default) also
undistort_images, patch_match_stereo, stereo_fusion and poisson_meshing for the next round's mesh (the record's
`dense`: fused points, mesh vertices, the mesh). --dense cuda stops before anything runs where pycolmap has no
CUDA; --dense none keeps the input mesh in every round. Same layout as loop.sh (L = W/loop unless --out):
L/round_N/{clean,database.db,sparse,dense,eval.json,stats.json,pycolmap.log}, L/table.md, L/settings.txt; a
round is written to round_N.partial and renamed when complete, and a rerun goes on from the last complete round.
Beyond loop.sh's table, every record holds the colour spread and the points with track length >= 3
(scripts/hlr_loop.py); on an hlr synth workspace, as in loop.sh, the mean distance of the round's meshes (used
and made) to W/ground_truth/mesh.ply. The databases are copies of W/database.db with the features cleared; pycolmap 4.x
upgrades a copy of a COLMAP 3.8 database to the 4.x schema (hlr reads both). The functions below can be
called from Python: `run_loop(...)`, `second_pass(...)`.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import hlr_loop  # noqa: E402


class LoopError(Exception):
    pass


def say(msg: str) -> None:
    print(f"hlr: {msg}", file=sys.stderr, flush=True)


def find_hlr(explicit: str | None) -> Path:
    repo = Path(__file__).resolve().parent.parent
    cands = [explicit, os.environ.get("HLR_BIN"), shutil.which("hlr"),
             str(Path(os.environ.get("CARGO_TARGET_DIR", repo / "target")) / "release/hlr")]
    for c in cands:
        if c:
            p = Path(c)
            if p.is_file() and os.access(p, os.X_OK):
                return p
            if c == explicit:
                raise LoopError(f"--hlr {c}: does not exist or is not executable")
    raise LoopError("hlr not found: build it (cargo build --release -p hlr-stage), put it on PATH, or pass --hlr")


class Round:
    """Logging of one round: every call's line to stderr and to the round's pycolmap.log."""

    def __init__(self, log: Path):
        self.log = log

    def note(self, line: str) -> None:
        print(f"+ {line}", file=sys.stderr, flush=True)
        with open(self.log, "a") as f:
            f.write(f"+ {line}\n")

    def run(self, name: str, argv: list, stdout: Path | None = None) -> None:
        argv = [str(a) for a in argv]
        self.note(shlex.join(argv))
        with open(self.log, "a") as log:
            out = open(stdout, "w") if stdout else log
            try:
                p = subprocess.run(argv, stdout=out, stderr=log, stdin=subprocess.DEVNULL)
            finally:
                if stdout:
                    out.close()
        if p.returncode != 0:
            tail = "".join(open(self.log).readlines()[-15:])
            raise LoopError(f"step {name} failed (exit status {p.returncode}); the last lines of its output "
                            f"(all of it in {self.log}):\n{tail}")

    def call(self, name: str, fn, *args, shown_args: list[str] | None = None, **kwargs):
        def show(v):
            if isinstance(v, (bool, int, float, str)):
                return repr(v)
            if isinstance(v, Path):
                return repr(str(v))
            if hasattr(type(v), "__members__"):  # a pybind11 enum such as Device.cpu
                return f"{type(v).__name__}.{v.name}"
            return type(v).__name__ + "(...)"
        shown = ", ".join((shown_args or [show(a) for a in args]) + [f"{k}={show(v)}" for k, v in kwargs.items()])
        self.note(f"pycolmap.{fn.__name__}({shown})")
        try:
            return fn(*args, **kwargs)
        except Exception as e:  # pycolmap raises RuntimeError / ValueError with COLMAP's message
            raise LoopError(f"step {name} failed: {e} (log: {self.log})") from e


def second_pass(rnd: Round, database: Path, images: Path, model: Path, out: Path, threads: int, device):
    """A copy of `database` with the features cleared (so image and camera ids agree with `model`), SIFT on
    `images`, exhaustive matching, triangulation with `model`'s poses (clear_points). Returns the Reconstruction."""
    import pycolmap
    db_path = out / "database.db"
    shutil.copyfile(database, db_path)
    rnd.note(f"clear keypoints, descriptors, matches, two-view geometries of {db_path}")
    db = pycolmap.Database.open(str(db_path))
    try:
        db.clear_keypoints()
        db.clear_descriptors()
        db.clear_matches()
        db.clear_two_view_geometries()
    finally:
        db.close()
    eo = pycolmap.FeatureExtractionOptions()
    eo.num_threads = threads
    rnd.call("extract_features", pycolmap.extract_features, db_path, images, extraction_options=eo, device=device)
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = threads
    rnd.call("match_exhaustive", pycolmap.match_exhaustive, db_path, matching_options=mo, device=device)
    (out / "sparse").mkdir()
    rec = pycolmap.Reconstruction(str(model))
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = threads
    return rnd.call("triangulate_points", pycolmap.triangulate_points, rec, db_path, images, out / "sparse",
                    clear_points=True, options=opts,
                    shown_args=[f"pycolmap.Reconstruction({str(model)!r})", repr(str(db_path)), repr(str(images)),
                                repr(str(out / "sparse"))])


def dense_pass(rnd: Round, out: Path, images: Path, threads: int, mvs) -> dict:
    """undistort_images, patch_match_stereo (geometric consistency), stereo_fusion and poisson_meshing of `mvs`
    (pycolmap, or a stand-in with the same four functions) on the pass in `out`: out/dense/meshed-poisson.ply.
    Returns the fused points' and the mesh's vertex counts (from their PLY headers)."""
    import pycolmap
    dense = out / "dense"
    rnd.call("undistort_images", mvs.undistort_images, dense, out / "sparse", images, num_threads=threads)
    pm = pycolmap.PatchMatchOptions()
    pm.geom_consistency = True
    rnd.call("patch_match_stereo", mvs.patch_match_stereo, dense, options=pm)
    fo = pycolmap.StereoFusionOptions()
    fo.num_threads = threads
    rnd.call("stereo_fusion", mvs.stereo_fusion, dense / "fused.ply", dense, input_type="geometric", options=fo,
             output_type="ply")
    mo = pycolmap.PoissonMeshingOptions()
    mo.num_threads = threads
    rnd.call("poisson_meshing", mvs.poisson_meshing, dense / "fused.ply", dense / "meshed-poisson.ply", options=mo)
    return {"fused_points": ply_vertices(dense / "fused.ply"),
            "mesh_vertices": ply_vertices(dense / "meshed-poisson.ply")}


def ply_vertices(path: Path) -> int:
    """The vertex count in a PLY file's header; a file that is not a PLY is an error naming it."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except FileNotFoundError:
        raise LoopError(f"{path}: the dense step that writes it left no file")
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise LoopError(f"{path}: not a PLY file (no 'ply ... end_header' header)")
    for line in head[:end].decode("ascii", "replace").splitlines():
        w = line.split()
        if len(w) == 3 and w[:2] == ["element", "vertex"] and w[2].isdigit():
            return int(w[2])
    raise LoopError(f"{path}: its PLY header has no 'element vertex N' line")


def sparse_mesh_pass(rnd: Round, hlr_bin: Path, ws: Path, out: Path, *, neighbours: int = 20,
                     trim: float = 5.0) -> Path:
    """A mesh of the pass's sparse points, as reconstruct.sh and loop.sh make it without CUDA: `hlr
    oriented-points` (normals from the `neighbours` nearest points, towards the cameras), Poisson with `trim`,
    and the origin record `hlr inspect` and the report show. Where the trim leaves no surface (a few hundred
    points sit wholly below it), the trim is lowered by 30 % at a time, at most five times (pycolmap does not
    hand back the density range the CLI logs, which loop.sh uses instead)."""
    import pycolmap
    dense = out / "dense"
    dense.mkdir(exist_ok=True)
    points, mesh = dense / "sparse-points.ply", dense / "meshed-poisson.ply"
    rnd.run("hlr oriented-points", [hlr_bin, "oriented-points", "--workspace", ws, "--sparse", out / "sparse",
                                    "--out", points, "--neighbours", str(neighbours), "--quiet"])
    partial = dense / "meshed-poisson.partial.ply"
    for attempt in range(6):
        opts = pycolmap.PoissonMeshingOptions()
        opts.trim = trim
        rnd.call("poisson_meshing", pycolmap.poisson_meshing, points, partial, options=opts,
                 shown_args=[repr(str(points)), repr(str(partial)), f"trim={trim:g}"])
        faces = hlr_loop.ply_count(partial, "face")
        if faces:
            break
        if attempt == 5:
            raise LoopError(f"poisson_meshing left no surface of {points} down to trim {trim:g}")
        trim = round(trim * 0.7, 2)
        say(f"poisson_meshing left no surface: again at trim {trim:g}")
    os.replace(partial, mesh)
    origin = {"source": "sparse", "num_points": hlr_loop.ply_count(points, "vertex"),
              "points_file": points.name, "neighbours": neighbours, "mesher": "poisson_mesher", "trim": trim,
              "mesh_bytes": mesh.stat().st_size}
    (dense / "meshed-poisson.origin.json").write_text(json.dumps(origin, indent=2) + "\n")
    return mesh


def run_loop(workspace: Path, iterations: int, *, mesh: Path | None = None, out: Path | None = None,
             dense: str = "auto", threads: int = -1, hlr: str | None = None, hlr_args: list[str] = (),
             dense_api=None) -> list[dict]:
    """Runs (or resumes) the loop; returns the records of rounds 0..iterations. `dense_api`: what the dense
    steps call (`has_cuda` and the four functions of `dense_pass`); pycolmap unless given (tests pass a stand-in
    that says it has CUDA, as the shell loop's tests do with a stand-in COLMAP)."""
    import pycolmap
    mvs = pycolmap if dense_api is None else dense_api
    if dense not in ("auto", "cuda", "sparse", "none"):
        raise LoopError(f"--dense {dense}: expected auto, cuda, sparse or none")
    # Before anything runs or is written: --dense cuda needs a pycolmap built with CUDA.
    if dense == "cuda" and not mvs.has_cuda:
        raise LoopError(f"--dense cuda: this pycolmap ({pycolmap.__version__}) was built without CUDA "
                        "(pycolmap.has_cuda is False), so it has no patch_match_stereo; install pycolmap-cuda12 "
                        "(scripts/cuda-bundle.sh packs it for a machine without network) or pass --dense auto|none")
    if iterations < 1:
        raise LoopError(f"--iterations {iterations}: expected a whole number >= 1")
    ws = Path(workspace).resolve()
    if not ws.is_dir():
        raise LoopError(f"--workspace {workspace}: no such folder")
    if mesh is not None and not Path(mesh).is_file():
        raise LoopError(f"--mesh {mesh}: no such file")
    hlr_bin = find_hlr(hlr)
    loop = Path(out).resolve() if out else ws / "loop"
    loop.mkdir(parents=True, exist_ok=True)

    inspect = ["inspect", "--workspace", ws, "--json", "--quiet"] + (["--mesh", Path(mesh).resolve()] if mesh else [])
    p = subprocess.run([str(hlr_bin), *map(str, inspect)], capture_output=True, text=True)
    if p.returncode != 0:
        raise LoopError(f"hlr inspect --workspace {ws} failed:\n{p.stderr}")
    info = json.loads(p.stdout)
    if info["layout"] != "sparse":
        raise LoopError(f"{ws}: hlr reads it as an undistorted (dense) workspace; the loop runs on the original "
                        "images: pass the project folder (with images/ and sparse/N)")
    if not info.get("database"):
        raise LoopError(f"{ws} has no database.db: the loop's passes start from a copy of the database the model "
                        "was made from (reconstruct.sh writes it), so that image and camera ids agree")
    if not info.get("mesh"):
        raise LoopError(f"{ws}: no mesh found (W/dense/meshed-poisson.ply or meshed-delaunay.ply): pass --mesh PATH")
    images, model = Path(info["images_path"]), Path(info["sparse_path"])
    database, input_mesh = Path(info["database"]["path"]), Path(info["mesh"]["path"])
    gt = ws / "ground_truth" if (ws / "ground_truth/diffuse").is_dir() else None

    run_dense = dense in ("auto", "cuda") and mvs.has_cuda
    run_sparse = not run_dense and dense != "none"
    if not run_dense:
        why = {"none": "--dense none", "sparse": "--dense sparse"}.get(
            dense, f"this pycolmap ({pycolmap.__version__}, built without CUDA) has no patch_match_stereo")
        if run_sparse:
            say(f"dense stereo skipped: {why}; each round meshes its pass's sparse points (hlr oriented-points, "
                f"poisson_meshing), for the next round")
        else:
            say(f"dense stereo skipped: {why}; every round uses the input mesh {input_mesh}")
    device = pycolmap.Device.auto if pycolmap.has_cuda else pycolmap.Device.cpu

    settings = (f"driver=loop.py\nworkspace={ws}\nmodel={model}\ndatabase={database}\nmesh={input_mesh}\n"
                f"dense={'yes' if run_dense else 'sparse' if run_sparse else 'no'}\nhlr_run_args={' '.join(hlr_args)}\n")
    sfile = loop / "settings.txt"
    if sfile.exists() and sfile.read_text() != settings:
        raise LoopError(f"{loop} was made with other settings; pass the same flags, or remove it (or use --out) "
                        f"to start over:\n  was: {sfile.read_text()!r}\n  now: {settings!r}")
    sfile.write_text(settings)
    for stale in sorted(loop.glob("round_*.partial")):
        say(f"removing {stale} (an interrupted round)")
        shutil.rmtree(stale)

    records = []
    thread_args = ["--threads", str(threads)] if threads > 0 else []
    for n in range(iterations + 1):
        final = loop / f"round_{n}"
        if final.is_dir():
            say(f"round {n}: complete, kept ({final})")
            records.append(hlr_loop.read_json(final / "stats.json"))
            continue
        part = loop / f"round_{n}.partial"
        part.mkdir()
        rnd = Round(part / "pycolmap.log")
        t0 = time.monotonic()
        if n == 0:
            say(f"round 0: the original pass on {images} (poses of {model})")
            pass_images, report, mesh_used, mesh_source, used_model = images, None, None, None, model
            ev_pred = images
        else:
            prev = loop / f"round_{n - 1}"
            mesh_used, mesh_source = input_mesh, "input"
            if (prev / "dense/meshed-poisson.origin.json").is_file():
                mesh_used, mesh_source = prev / "dense/meshed-poisson.ply", f"round {n - 1} sparse points"
            elif (prev / "dense/meshed-poisson.ply").is_file():
                mesh_used, mesh_source = prev / "dense/meshed-poisson.ply", f"round {n - 1} poisson_meshing"
            used_model = prev / "sparse"
            say(f"round {n}/{iterations}: hlr run on the original images, model round_{n - 1}/sparse, mesh {mesh_used}")
            rnd.run("hlr run", [hlr_bin, "run", "--workspace", ws, "--images", images, "--sparse", used_model,
                                "--database", prev / "database.db", "--mesh", mesh_used, "--out", part / "clean",
                                "--quiet", *thread_args, *hlr_args])
            report = hlr_loop.read_json(part / "clean/hlr/report.json")
            pass_images, ev_pred = part / "clean/images", part / "clean"
        ev = None
        if gt is not None:
            rnd.run("hlr eval", [hlr_bin, "eval", "--pred", ev_pred, "--gt", gt, "--json", "--quiet"],
                    stdout=part / "eval.json")
            ev = hlr_loop.read_json(part / "eval.json")
        if n > 0:
            say(f"round {n}/{iterations}: second pass on the cleaned images")
        rec = second_pass(rnd, database, pass_images, model, part, threads, device)
        dense_made = None
        if n > 0 and run_dense:
            say(f"round {n}/{iterations}: dense stereo and Poisson mesh of the cleaned pass")
            dense_made = dense_pass(rnd, part, pass_images, threads, mvs)
            dense_made["mesh_made"] = str(final / "dense/meshed-poisson.ply")
        elif n > 0 and run_sparse:
            sparse_mesh_pass(rnd, hlr_bin, ws, part)
        stats = hlr_loop.model_stats(rec)
        stats.update(hlr_loop.spread_parts(rec, pass_images, images, hlr_loop.ground_truth_diffuse(ws)))
        final_images = str(pass_images).replace(str(part), str(final), 1)
        made = part / "dense/meshed-poisson.ply"
        true_mesh = ws / "ground_truth/mesh.ply"
        record = hlr_loop.make_record(n, final_images, str(used_model), stats, report=report, ev=ev,
                                      mesh=str(mesh_used) if mesh_used else None, mesh_source=mesh_source,
                                      seconds=round(time.monotonic() - t0, 1),
                                      mesh_made=str(made) if n > 0 and made.is_file() else None,
                                      true_mesh=str(true_mesh) if true_mesh.is_file() else None)
        if dense_made is not None:
            record["dense"] = dense_made
        (part / "stats.json").write_text(json.dumps(record, indent=1) + "\n")
        os.replace(part, final)
        hlr_loop.write_atomic(loop / "table.md", hlr_loop.table(hlr_loop.complete_rounds(loop)))
        say(f"round {n} complete: {final}")
        records.append(record)
    return records


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    hlr_args = []
    if "--" in argv:
        i = argv.index("--")
        argv, hlr_args = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(prog="loop.py", description=__doc__.split("\n")[0],
                                 epilog="Arguments after -- go to every `hlr run` (e.g. -- --max-iters 300).")
    ap.add_argument("--workspace", required=True, type=Path)
    ap.add_argument("--iterations", required=True, type=int)
    ap.add_argument("--mesh", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--dense", choices=["auto", "cuda", "sparse", "none"], default="auto")
    ap.add_argument("--threads", type=int, default=-1)
    ap.add_argument("--hlr")
    a = ap.parse_args(argv)
    import pycolmap
    pycolmap.logging.minloglevel = 1  # COLMAP's INFO lines would bury the steps; warnings and errors stay
    try:
        run_loop(a.workspace, a.iterations, mesh=a.mesh, out=a.out, dense=a.dense, threads=a.threads,
                 hlr=a.hlr, hlr_args=hlr_args)
    except LoopError as e:
        print(f"loop.py: error: {e}", file=sys.stderr)
        return 2
    loop = a.out or a.workspace / "loop"
    say(f"table ({loop / 'table.md'}):")
    sys.stderr.write((loop / "table.md").read_text())
    say("colour spread (0-255) at each pass's points:")
    sys.stderr.write(hlr_loop.spread_table(hlr_loop.complete_rounds(loop)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
