"""ctypes binding to libespeak-ng (API revision 12), as shipped by the ``espeakng-loader`` wheel.

espeak-ng is GPL-3 and an optional extra (``pip install 'espace-live[synth]'``); this module loads
it lazily, on first use, so importing it costs nothing and the filter never loads it. espeak is
global state (one voice, one set of parameters, one callback): every call holds :data:`LOCK`.
"""

from __future__ import annotations

import _ctypes
import ctypes
import threading
from typing import Any

import numpy as np

from espace_live.errors import MissingDependencyError, UsageError

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_PHONEME_EVENTS = 0x0001
_INIT_DONT_EXIT = 0x8000
_CHARS_UTF8 = 1
_SSML = 0x10
_POS_CHARACTER = 1
_BUFFER_MS = 0  # espeak's default 60 ms chunks; larger ones change nothing

EV_WORD = 1
EV_PHONEME = 7
_EV_SAMPLERATE = 8

_P_RATE, _P_VOLUME, _P_PITCH, _P_RANGE, _P_WORDGAP = 1, 2, 3, 4, 7


class _EventId(ctypes.Union):
    _fields_ = (
        ("number", ctypes.c_int),
        ("name", ctypes.c_char_p),
        ("string", ctypes.c_char * 8),  # phoneme mnemonic, NUL-terminated unless 8 bytes long
    )


class _Event(ctypes.Structure):
    _fields_ = (
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),  # 1-based character index into the text passed
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),  # ms
        ("sample", ctypes.c_int),  # sample index into the message's audio
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    )


_CALLBACK = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event)
)

# One raw event: (type, text_position, sample, phoneme mnemonic or "").
RawEvent = tuple[int, int, int, str]


class _Engine:
    """The loaded library, its sample rate and the buffers the callback fills."""

    def __init__(self) -> None:
        try:
            import espeakng_loader
        except ImportError as exc:
            raise MissingDependencyError(
                "speech synthesis needs espeak-ng: pip install 'espace-live[synth]'"
            ) from exc
        try:
            lib = ctypes.CDLL(espeakng_loader.get_library_path())
            data = espeakng_loader.get_data_path()
        except (OSError, RuntimeError) as exc:
            raise MissingDependencyError(
                f"espeak-ng from espeakng-loader cannot be loaded ({exc}): "
                "reinstall it with pip install 'espace-live[synth]'"
            ) from exc
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_Initialize.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int)
        lib.espeak_SetSynthCallback.restype = None
        lib.espeak_SetSynthCallback.argtypes = (_CALLBACK,)
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.c_int)
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetVoiceByName.argtypes = (ctypes.c_char_p,)
        lib.espeak_Terminate.restype = ctypes.c_int
        lib.espeak_Terminate.argtypes = ()
        lib.espeak_Synth.restype = ctypes.c_int
        lib.espeak_Synth.argtypes = (
            ctypes.c_void_p,
            ctypes.c_size_t,
            ctypes.c_uint,
            ctypes.c_int,
            ctypes.c_uint,
            ctypes.c_uint,
            ctypes.c_void_p,
            ctypes.c_void_p,
        )
        rate = lib.espeak_Initialize(
            _AUDIO_OUTPUT_SYNCHRONOUS,
            _BUFFER_MS,
            data.encode(),
            _INIT_PHONEME_EVENTS | _INIT_DONT_EXIT,
        )
        if rate <= 0:
            raise MissingDependencyError(
                f"espeak-ng failed to initialise with its data at {data}: "
                "reinstall it with pip install 'espace-live[synth]'"
            )
        self.lib = lib
        self.sample_rate = int(rate)
        self.voice = ""
        self.chunks: list[np.ndarray] = []
        self.events: list[RawEvent] = []
        # Kept on the instance: ctypes does not hold a reference to the callback it is given.
        self.callback = _CALLBACK(self._on_synth)
        lib.espeak_SetSynthCallback(self.callback)

    def close(self) -> None:
        """Terminate espeak and unload the library, so the next load starts from scratch."""
        self.lib.espeak_Terminate()
        unload = getattr(_ctypes, "dlclose", None)
        if unload is not None:
            unload(self.lib._handle)

    def _on_synth(self, wav: Any, n: int, events: Any) -> int:
        if wav and n > 0:
            self.chunks.append(np.ctypeslib.as_array(wav, (n,)).copy())
        i = 0
        while events[i].type != 0:  # espeakEVENT_LIST_TERMINATED
            ev = events[i]
            name = ""
            if ev.type == EV_PHONEME:
                name = ev.id.string.split(b"\0", 1)[0].decode("utf-8", "replace")
            if ev.type != _EV_SAMPLERATE:
                self.events.append((int(ev.type), int(ev.text_position), int(ev.sample), name))
            i += 1
        return 0

    def run(
        self, text: str, *, voice: str, rate: int, pitch: int, pitch_range: int, ssml: bool
    ) -> tuple[np.ndarray, list[RawEvent]]:
        """Synthesise ``text``; return int16 samples and the raw events. Hold ``LOCK``."""
        if voice != self.voice:
            if self.lib.espeak_SetVoiceByName(voice.encode()) != 0:
                raise UsageError(f"espeak-ng has no voice {voice!r}")
            self.voice = voice
        self.lib.espeak_SetParameter(_P_RATE, int(np.clip(rate, 80, 450)), 0)
        self.lib.espeak_SetParameter(_P_PITCH, int(np.clip(pitch, 0, 100)), 0)
        self.lib.espeak_SetParameter(_P_RANGE, int(np.clip(pitch_range, 0, 100)), 0)
        self.lib.espeak_SetParameter(_P_VOLUME, 100, 0)
        self.lib.espeak_SetParameter(_P_WORDGAP, 0, 0)
        self.chunks, self.events = [], []
        data = text.encode("utf-8") + b"\0"
        flags = _CHARS_UTF8 | (_SSML if ssml else 0)
        err = self.lib.espeak_Synth(data, len(data), 0, _POS_CHARACTER, 0, flags, None, None)
        if err != 0:
            raise RuntimeError(f"espeak_Synth failed with code {err}")
        audio = np.concatenate(self.chunks) if self.chunks else np.zeros(0, np.int16)
        events, self.chunks, self.events = self.events, [], []
        return audio.astype(np.int16, copy=False), events


LOCK = threading.RLock()
_ENGINE: _Engine | None = None


def engine(*, fresh: bool = False) -> _Engine:
    """The loaded engine; with ``fresh``, a newly loaded library.

    espeak-ng keeps synthesis state in static variables that no API call resets (repeating a
    message gives a few samples more or less each time), so a rendering that must be
    reproducible starts from a freshly loaded library: terminate it, unload it (dlclose), load
    it again. That costs about 1 ms plus 3 ms to load the voice.
    """
    global _ENGINE
    with LOCK:
        if _ENGINE is not None and fresh:
            _ENGINE.close()
            _ENGINE = None
        if _ENGINE is None:
            _ENGINE = _Engine()
        return _ENGINE
