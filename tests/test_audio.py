"""Reading audio tracks on the video's clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from espace_live.errors import InputError
from espace_live.media.audio import read_audio
from espace_live.media.testclip import write_test_clip


def _onset(samples: np.ndarray) -> int:
    return int(np.argmax(np.abs(samples) > 0.05))


@pytest.mark.parametrize("ext", ["mp4", "mkv", "nut"])
def test_audio_is_placed_on_the_video_clock(tmp_path: Path, ext: str) -> None:
    # The tone starts with the first frame; containers that keep AAC's priming samples report
    # them as a negative offset, so onset time on the video clock is the same everywhere.
    clip = write_test_clip(tmp_path / f"c.{ext}", size=(64, 48), frames=30)
    track = read_audio(clip)
    onset_time = track.offset + _onset(track.samples) / track.sample_rate
    assert abs(onset_time) < 1e-3
    assert track.sample_rate == 48000
    assert abs(track.duration - track.offset * -1 * (ext == "nut") - 1.0) < 0.03


def test_resampling_and_errors(tmp_path: Path) -> None:
    clip = write_test_clip(tmp_path / "c.mkv", size=(64, 48), frames=30)
    track = read_audio(clip, sample_rate=16000)
    assert track.sample_rate == 16000 and abs(track.duration - 1.0) < 0.03
    spectrum = np.abs(np.fft.rfft(track.samples[2000:14000]))
    assert abs(np.argmax(spectrum) * 16000 / 12000 - 440) < 3
    silent = write_test_clip(tmp_path / "v.mp4", size=(64, 48), frames=5, audio=False)
    with pytest.raises(InputError, match="no audio"):
        read_audio(silent)
    with pytest.raises(InputError, match="no such file"):
        read_audio(tmp_path / "missing.mp4")
