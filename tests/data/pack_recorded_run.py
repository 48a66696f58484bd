"""Pack a recorded run (``farm run ... --record``) into the small archive the replay test reads.

The frames are re-encoded as uncompressed PNGs (the same pixels) so that xz, across files, finds
what consecutive frames share: about 1 kB a frame instead of PNG's 5 kB. Model paths become the
shipped weights' paths inside the data root, so the archive replays on any checkout.

    python tests/data/pack_recorded_run.py outputs/exp1/<run> tests/data/recorded_exp1_step.tar.xz
"""

from __future__ import annotations

import json
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

import cv2

STORED = [cv2.IMWRITE_PNG_COMPRESSION, 0]
FILES = ("config.json", "ticks.csv", "summary.json", "trials.jsonl")


def pack(run: Path, out: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / run.name
        (root / "record").mkdir(parents=True)
        for name in FILES:
            if (run / name).exists():
                shutil.copy2(run / name, root / name)
        record = run / "record"
        for name in ("hand.json", "commands.jsonl"):
            shutil.copy2(record / name, root / "record" / name)
        nodes = json.loads((record / "nodes.json").read_text())
        for finger, node in nodes.items():
            if node.get("model"):
                node["model"]["weights"] = f"weights/{finger}/{Path(node['model']['weights']).name}"
        (root / "record" / "nodes.json").write_text(json.dumps(nodes, indent=2))
        shutil.copytree(record / "references", root / "record" / "references")
        for folder in sorted((record / "frames").iterdir()):
            dest = root / "record" / "frames" / folder.name
            (dest / "processed_images").mkdir(parents=True)
            shutil.copy2(folder / "targets.csv", dest / "targets.csv")
            for png in sorted((folder / "processed_images").glob("*.png")):
                image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
                cv2.imwrite(str(dest / "processed_images" / png.name), image, STORED)
        with tarfile.open(out, "w:xz", preset=9) as tar:
            tar.add(root, arcname=run.name)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    pack(Path(sys.argv[1]), Path(sys.argv[2]))
