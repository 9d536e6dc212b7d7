"""RGB-D frames per second per core of the VLN-CE simulator's renderers.

    python benchmarks/render.py [--frames 300] [--repeats 3]

Scenes: a generated house (``vln.plugins.envs.rooms``, y-up .glb + box sidecar) and
``../shared/data/scenes/simple_room.glb`` (z-up, from habitat-sim's test assets), each rendered by
embree (one ray per pixel) and by the box renderer (simple_room's cubes are axis-aligned, so a
sidecar is derived from its scene graph here). Square images 64, 128, 256, HFOV 90, camera 1.25 m
above random navigable points with random headings; one render gives RGB and depth together.
Figures are CPU time of this process (``time.process_time``), so other load on the machine
inflates them less than wall time would; best of ``--repeats`` runs. Also checks that the two
renderers agree (fraction of pixels whose colour differs).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from vln.plugins.envs.vlnce.mesh import face_colors
from vln.plugins.envs.vlnce.renderer import Boxes, CameraSpec
from vln.plugins.envs.vlnce.simulator import SceneSpec, load_scene

ROOT = Path(__file__).resolve().parents[1]
SIMPLE_ROOM = ROOT.parent / "shared" / "data" / "scenes" / "simple_room.glb"
SIZES = (64, 128, 256)


def generated_house(out: Path) -> Path:
    """A house from the rooms generator when it is installed, else a hand-made box house."""
    glb = out / "house.glb"
    try:
        from vln.plugins.envs.rooms.house import generate_house
    except ImportError:
        generate_house = None
    if generate_house is not None:
        generate_house(0).save(glb)
        return glb
    sys.path.insert(0, str(ROOT / "tests"))
    from sim_helpers import box_house

    box_house().save(glb)
    return glb


def simple_room_with_sidecar(out: Path) -> Path:
    """simple_room.glb and a sidecar of its cubes, read off its (axis-aligned) node transforms."""
    dst = out / "simple_room.glb"
    shutil.copy(SIMPLE_ROOM, dst)
    scene = trimesh.load(dst, force="scene")
    lo, hi, colors = [], [], []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geom = scene.geometry[name]
        v = trimesh.transform_points(geom.vertices, transform)
        a, b = v.min(axis=0), v.max(axis=0)
        on_faces = np.isclose(v, a, atol=1e-5) | np.isclose(v, b, atol=1e-5)
        if not on_faces.any(axis=1).all():
            raise SystemExit(f"{SIMPLE_ROOM}: node {node} is not an axis-aligned box")
        lo.append(a)
        hi.append(b)
        colors.append(face_colors(geom)[0])
    boxes = Boxes(np.array(lo), np.array(hi), np.array(colors, dtype=np.uint8))
    side = dst.with_suffix(".boxes.json")
    data = boxes.to_json()
    data["up_axis"] = "z"  # the file's own frame
    side.write_text(json.dumps(data))
    return dst


def poses(scene, n: int, seed: int = 0) -> list[tuple[np.ndarray, float]]:
    rng = np.random.default_rng(seed)
    pts = scene.navgrid.sample_navigable(rng, n)
    return [(p + np.array([0.0, 1.25, 0.0]), float(rng.uniform(-np.pi, np.pi))) for p in pts]


def fps(render, views, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        for eye, heading in views:
            render(eye, heading)
        best = min(best, time.process_time() - start)
    return len(views) / best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"# {platform.machine()} {platform.processor() or ''}, Python {platform.python_version()}, "
          f"numpy {np.__version__}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        scenes = [("generated house", generated_house(Path(tmp)), "y")]
        if SIMPLE_ROOM.is_file():
            scenes.append(("simple_room", simple_room_with_sidecar(Path(tmp)), "z"))
        else:
            print(f"# {SIMPLE_ROOM} not found: simple_room skipped")
        for label, path, up in scenes:
            scene = load_scene(SceneSpec(str(path), up))
            r = scene.renderer
            views = poses(scene, args.frames)
            for size in SIZES:
                cam = CameraSpec(size, size, 90.0, 0.0, 10.0)
                differ = 0.0
                for eye, heading in views[:20]:
                    a = r.embree.render(eye, heading, 0.0, cam)[0]
                    b = r.box.render(eye, heading, cam)[0]
                    differ = max(differ, float((np.abs(a.astype(int) - b).max(axis=-1) > 2).mean()))
                e = fps(lambda eye, h, cam=cam, r=r: r.embree.render(eye, h, 0.0, cam), views, args.repeats)
                b = fps(lambda eye, h, cam=cam, r=r: r.box.render(eye, h, cam), views, args.repeats)
                rows.append((label, len(scene.mesh.faces), len(r.box.boxes.lo), size, e, b, differ))
                print(f"{label:16s} {size:4d}^2  embree {e:7.0f} fps   boxes {b:7.0f} fps   "
                      f"max differing pixels {differ:.4f}", flush=True)
    print("\n| scene | triangles | boxes | size | embree frames/s | box renderer frames/s | speed-up "
          "| max pixels differing |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for label, tris, nbox, size, e, b, differ in rows:
        print(f"| {label} | {tris} | {nbox} | {size}² | {e:.0f} | {b:.0f} | {b / e:.1f}x | {differ:.2%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
