"""A lawn folder for ``--photos`` from the real photos (issue 31 item 4): grass photos tile it, flowers are its plants.

``bench/real_photos.py`` rebuilds the photos from public repositories at pinned commits; this lays
them out the way ``biomow demo --photos`` and ``biomow season --photos`` read a folder
(docs/lawn-simulator.md, "Your own photos"): ``grass/`` (every grass photo: the path holds
"grass"), ``dandelion/`` and ``daisy/`` (a plant's kind is its folder's name). Files are hard
links where the file system allows, else copies; nothing here is committed (the licences of some
photos do not allow it, see ``out/real-photos/ATTRIBUTION.txt``).

Run: ``python bench/photo_lawn.py [--mirror /work/.mirror] [--out out/photo-lawn]``, then e.g.
``biomow season --photos out/photo-lawn --out out/season-photos``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.real_photos_sources import DEFAULT_MIRROR, Photo, SnapshotMissing, rebuild  # noqa: E402


def lay_out_lawn(photos: list[Photo], photos_dir: Path, lawn_dir: Path) -> dict[str, int]:
    """``lawn_dir/<kind>/<photo>`` for every photo (its old contents replaced); photos per kind."""
    shutil.rmtree(lawn_dir, ignore_errors=True)
    counts: dict[str, int] = {}
    for photo in photos:
        folder = lawn_dir / photo.source.kind
        folder.mkdir(parents=True, exist_ok=True)
        src, dst = photos_dir / photo.name, folder / photo.name
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
        counts[photo.source.kind] = counts.get(photo.source.kind, 0) + 1
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mirror", type=Path, default=DEFAULT_MIRROR,
                        help="folder holding the repositories' snapshots (see bench/real_photos.py)")
    parser.add_argument("--photos", type=Path, default=ROOT / "out" / "real-photos" / "photos",
                        help="where the rebuilt photos go (shared with bench/real_photos.py)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "photo-lawn", help="the lawn folder to lay out")
    args = parser.parse_args(argv)
    try:
        photos, _ = rebuild(args.mirror, args.photos)
    except (SnapshotMissing, FileNotFoundError) as exc:
        print(f"bench/photo_lawn.py: {exc}", file=sys.stderr)
        return 2
    counts = lay_out_lawn(photos, args.photos, args.out)
    print(f"laid out {sum(counts.values())} photos in {args.out}: "
          + ", ".join(f"{n} {kind}" for kind, n in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
