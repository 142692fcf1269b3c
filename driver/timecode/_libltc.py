"""libltc (SMPTE linear timecode) through ctypes: `Decoder` (audio → frames, each with
the sample offsets it spans) and `Encoder` (timecode → 8-bit LTC audio).

Why ctypes: Debian ships the library (``libltc11``) but its headers only in ``-dev``,
and cffi would need them or a compiler at install time; the public API used here is a
dozen functions over three plain structs, declared below from ``ltc.h`` (libltc 1.3).
`LTCFrame` is 80 bits of ``unsigned int`` bitfields, which the C compiler lays out in
three ints (12 bytes, no packing attribute); ctypes lays out ``c_uint`` bitfields the
same way, and `_check_layout` makes sure of it once.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from dataclasses import dataclass

import numpy as np

from driver.errors import InputError
from driver.timecode.rates import Rate, Timecode

LIBRARY = "libltc.so.11"
_U = ctypes.c_uint

# LTC_TV_STANDARD: 525/60 (30, 29.97), 625/50 (25), 1125/60, film 24.
_TV_525_60, _TV_625_50, _TV_FILM_24 = 0, 1, 3


class LTCFrame(ctypes.Structure):
    _fields_ = [("frame_units", _U, 4), ("user1", _U, 4),
                ("frame_tens", _U, 2), ("dfbit", _U, 1), ("col_frame", _U, 1), ("user2", _U, 4),
                ("secs_units", _U, 4), ("user3", _U, 4),
                ("secs_tens", _U, 3), ("biphase_mark_phase_correction", _U, 1), ("user4", _U, 4),
                ("mins_units", _U, 4), ("user5", _U, 4),
                ("mins_tens", _U, 3), ("binary_group_flag_bit0", _U, 1), ("user6", _U, 4),
                ("hours_units", _U, 4), ("user7", _U, 4),
                ("hours_tens", _U, 2), ("binary_group_flag_bit1", _U, 1),
                ("binary_group_flag_bit2", _U, 1), ("user8", _U, 4),
                ("sync_word", _U, 16)]


class LTCFrameExt(ctypes.Structure):
    _fields_ = [("ltc", LTCFrame), ("off_start", ctypes.c_longlong),
                ("off_end", ctypes.c_longlong), ("reverse", ctypes.c_int),
                ("biphase_tics", ctypes.c_float * 80), ("sample_min", ctypes.c_ubyte),
                ("sample_max", ctypes.c_ubyte), ("volume", ctypes.c_double)]


class SMPTETimecode(ctypes.Structure):
    _fields_ = [("timezone", ctypes.c_char * 6), ("years", ctypes.c_ubyte),
                ("months", ctypes.c_ubyte), ("days", ctypes.c_ubyte), ("hours", ctypes.c_ubyte),
                ("mins", ctypes.c_ubyte), ("secs", ctypes.c_ubyte), ("frame", ctypes.c_ubyte)]


def _check_layout() -> None:
    # The C layout (gcc, x86-64 and aarch64): 12, then 16/24/32/36/356/357/360, 368; 13.
    assert ctypes.sizeof(LTCFrame) == 12, ctypes.sizeof(LTCFrame)
    assert (LTCFrameExt.off_start.offset, LTCFrameExt.reverse.offset,
            LTCFrameExt.volume.offset, ctypes.sizeof(LTCFrameExt)) == (16, 32, 360, 368)
    assert ctypes.sizeof(SMPTETimecode) == 13


_lib = None


def library() -> ctypes.CDLL:
    """The loaded libltc, its functions declared; InputError saying how to install it."""
    global _lib
    if _lib is not None:
        return _lib
    try:
        lib = ctypes.CDLL(LIBRARY)
    except OSError:
        found = ctypes.util.find_library("ltc")
        if not found:
            raise InputError("LTC needs libltc: install Debian's libltc11 (`sudo apt-get install "
                             "libltc11`; `make` does) or your system's libltc package") from None
        lib = ctypes.CDLL(found)
    _check_layout()
    p, c_int, c_double = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    sigs = {
        "ltc_decoder_create": (p, [c_int, c_int]),
        "ltc_decoder_free": (c_int, [p]),
        "ltc_decoder_write": (None, [p, ctypes.POINTER(ctypes.c_ubyte), ctypes.c_size_t,
                                     ctypes.c_longlong]),
        "ltc_decoder_write_float": (None, [p, ctypes.POINTER(ctypes.c_float), ctypes.c_size_t,
                                           ctypes.c_longlong]),
        "ltc_decoder_read": (c_int, [p, ctypes.POINTER(LTCFrameExt)]),
        "ltc_frame_to_time": (None, [ctypes.POINTER(SMPTETimecode), ctypes.POINTER(LTCFrame),
                                     c_int]),
        "ltc_encoder_create": (p, [c_double, c_double, c_int, c_int]),
        "ltc_encoder_free": (None, [p]),
        "ltc_encoder_set_timecode": (None, [p, ctypes.POINTER(SMPTETimecode)]),
        "ltc_encoder_encode_frame": (None, [p]),
        "ltc_encoder_inc_timecode": (c_int, [p]),
        "ltc_encoder_get_buffersize": (ctypes.c_size_t, [p]),
        "ltc_encoder_copy_buffer": (c_int, [p, ctypes.POINTER(ctypes.c_ubyte)]),
        "ltc_encoder_set_volume": (c_int, [p, c_double]),
    }
    for name, (restype, argtypes) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    _lib = lib
    return lib


@dataclass(frozen=True)
class LtcFrame:
    """One decoded LTC frame: its label, whether its drop-frame bit is set, and the
    stream's samples it spans (``start_sample`` its first transition, ``end_sample`` its
    last sample, counted from the stream's first)."""

    timecode: Timecode
    drop: bool
    start_sample: int
    end_sample: int
    reverse: bool


class Decoder:
    """libltc's decoder over one stream; `write` audio (float32 -1..1 or uint8), get the
    frames completed so far. Not thread-safe: one producer."""

    def __init__(self, sample_rate: int, fps: float = 25.0, queue: int = 64):
        self._lib = library()
        self._handle = self._lib.ltc_decoder_create(round(sample_rate / fps), queue)
        if not self._handle:
            raise MemoryError("ltc_decoder_create failed")
        self._written = 0
        self._ext = LTCFrameExt()
        self._stime = SMPTETimecode()

    def write(self, samples: np.ndarray) -> list[LtcFrame]:
        if samples.dtype == np.uint8:
            buf = np.ascontiguousarray(samples)
            self._lib.ltc_decoder_write(self._handle, buf.ctypes.data_as(
                ctypes.POINTER(ctypes.c_ubyte)), buf.size, self._written)
        else:
            buf = np.ascontiguousarray(samples, dtype=np.float32)
            self._lib.ltc_decoder_write_float(self._handle, buf.ctypes.data_as(
                ctypes.POINTER(ctypes.c_float)), buf.size, self._written)
        self._written += buf.size
        out = []
        ext, stime = self._ext, self._stime
        while self._lib.ltc_decoder_read(self._handle, ctypes.byref(ext)):
            self._lib.ltc_frame_to_time(ctypes.byref(stime), ctypes.byref(ext.ltc), 0)
            out.append(LtcFrame(Timecode(stime.hours, stime.mins, stime.secs, stime.frame),
                                bool(ext.ltc.dfbit), int(ext.off_start), int(ext.off_end),
                                bool(ext.reverse)))
        return out

    def close(self) -> None:
        if self._handle:
            handle, self._handle = self._handle, None
            self._lib.ltc_decoder_free(handle)

    def __del__(self):
        self.close()


def _standard(rate: Rate) -> int:
    return {24: _TV_FILM_24, 25: _TV_625_50}.get(rate.base, _TV_525_60)


def encode(start: Timecode, rate: Rate, frames: int, sample_rate: int = 48000,
           volume_dbfs: float = -3.0) -> np.ndarray:
    """`frames` frames of LTC from `start` at `rate` as uint8 audio (128 the centre),
    libltc's own encoder: the signal a timecode generator or a DAW's LTC track gives."""
    lib = library()
    handle = lib.ltc_encoder_create(float(sample_rate), rate.fps, _standard(rate), 0)
    if not handle:
        raise MemoryError("ltc_encoder_create failed")
    try:
        lib.ltc_encoder_set_volume(handle, volume_dbfs)
        stime = SMPTETimecode(b"+0000", 0, 1, 1, start.hours, start.mins, start.secs,
                              start.frame)
        lib.ltc_encoder_set_timecode(handle, ctypes.byref(stime))
        buf = (ctypes.c_ubyte * (lib.ltc_encoder_get_buffersize(handle) + 16))()
        chunks = []
        for _ in range(frames):
            lib.ltc_encoder_encode_frame(handle)
            n = lib.ltc_encoder_copy_buffer(handle, buf)
            chunks.append(np.frombuffer(buf, np.uint8, n).copy())
            lib.ltc_encoder_inc_timecode(handle)
        return np.concatenate(chunks) if chunks else np.zeros(0, np.uint8)
    finally:
        lib.ltc_encoder_free(handle)


def to_float(samples: np.ndarray) -> np.ndarray:
    """uint8 LTC audio as float32 -1..1 (for a WAV file)."""
    return ((samples.astype(np.float32) - 128.0) / 128.0).astype(np.float32)
