"""README pictures of a generated house: RGB, depth and top-down frames of one rooms episode.

    python benchmarks/generate_images.py [--out docs/images] [--split val_unseen] [--episode 0]

Renders with the simulator's own renderer and top-down map (what an agent sees), at 256x256 so
the pictures read at README size; the benchmark itself defaults to 64x64.
"""

from __future__ import annotations

import argparse
import dataclasses
import textwrap
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from PIL import Image, ImageDraw

from vln.plugins.envs.rooms import RoomsConfig, make_benchmark
from vln.plugins.envs.vlnce.env import scene_spec
from vln.plugins.envs.vlnce.simulator import SensorSpec, Simulator, heading_from_quaternion, load_scene
from vln.plugins.envs.vlnce.topdown import topdown_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/images")
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--episode", type=int, default=3)
    ap.add_argument("--step", type=int, default=32, help="expert steps taken before the frame")
    ap.add_argument("--data-dir", default="~/.cache/vln/data")
    args = ap.parse_args()
    bench = make_benchmark(OmegaConf.structured(RoomsConfig()), seed=0, data_dir=Path(args.data_dir))
    ep = bench.episodes(args.split)[args.episode]
    settings = dataclasses.replace(bench.settings, rgb_size=(256, 256), depth_size=(256, 256))
    scene = load_scene(scene_spec(ep, settings))
    sensors = SensorSpec(
        settings.rgb_size,
        settings.depth_size,
        settings.hfov,
        settings.min_depth,
        settings.max_depth,
        settings.sensor_height,
    )
    sim = Simulator(scene, sensors, forward_step=settings.forward_step, turn_angle=settings.turn_angle)
    sim.reset(np.asarray(ep.start_position), heading_from_quaternion(ep.start_rotation))
    for action in ep.gt_actions[: args.step]:
        sim.step(action)
    rgb, depth = sim.observe()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(out / "house_rgb.png")
    Image.fromarray((depth[..., 0] * 255).round().astype(np.uint8)).save(out / "house_depth.png")
    top = topdown_map(
        scene.navgrid,
        reference_path=np.asarray(ep.gt_locations),
        agent_path=np.asarray(sim.state.path),
        goal=np.asarray(ep.goal_position),
        pixels_per_cell=2,
    )
    Image.fromarray(top).save(out / "house_topdown.png")
    # one strip with the instruction under it, for the README
    h = 256
    tw = int(top.shape[1] * h / top.shape[0])
    strip = Image.new("RGB", (256 * 2 + tw + 20, h + 70), "white")
    strip.paste(Image.fromarray(rgb), (0, 0))
    strip.paste(Image.fromarray((depth[..., 0] * 255).round().astype(np.uint8)).convert("RGB"), (266, 0))
    strip.paste(Image.fromarray(top).resize((tw, h), Image.NEAREST), (532, 0))
    ImageDraw.Draw(strip).multiline_text(
        (6, h + 6), "\n".join(textwrap.wrap(ep.instruction, 150)), fill="black"
    )
    strip.save(out / "house_frames.png")
    print(f"episode {ep.episode_id} of {args.split} ({ep.scene_id}): {ep.instruction}")
    for name in ("house_rgb.png", "house_depth.png", "house_topdown.png", "house_frames.png"):
        print(out / name)


if __name__ == "__main__":
    main()
