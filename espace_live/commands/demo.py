"""``espace-live demo``: the README's main job.

Until the trained default model ships, the demo makes a test clip (a moving pattern with a tone),
runs it through the real pipeline with the filter skipped, and checks what came out: every frame,
in order, with its audio.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import av

from espace_live import pipeline
from espace_live.errors import EspaceError
from espace_live.media.sink import open_sink
from espace_live.media.source import open_source
from espace_live.media.testclip import read_index, write_test_clip


def main(args: argparse.Namespace) -> int:
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    clip = write_test_clip(out_dir / "input.mp4", size=(640, 480), frames=150)
    result = out_dir / "passthrough.mp4"
    with open_source(str(clip)) as src:
        sink = open_sink(str(result), audio_stream=src.audio_stream, fps=src.video.fps)
        stats = pipeline.run(src, sink)
    with av.open(str(result)) as c:
        indices = [read_index(f.to_ndarray(format="rgb24")) for f in c.decode(video=0)]
        has_audio = bool(c.streams.audio)
    if indices != list(range(150)) or not has_audio:
        raise EspaceError(f"demo output is wrong: {len(indices)} frames, audio={has_audio}")
    print(
        f"espace-live: demo wrote {result} ({stats.frames_out} frames, audio kept, "
        f"{stats.fps:.0f} fps) from {clip}",
        file=sys.stderr,
    )
    print(str(result))
    return 0
