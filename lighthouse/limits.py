"""The ranges a value may take where it enters (CLI options, META, TOML, CSV, recordings).

Stated once, each with the physics or the hardware it comes from; the loaders, the capture
reader and the command line check against these and nothing else (docs/errors.md lists them).
A value outside its range is an InputError naming the file and the field, never a result.
"""
from __future__ import annotations

import math

from . import firmware as fw

_INFO = fw.board_info()

# ---- the capture timer (META.board, `record --tick-hz/--counter-bits`) ---------------------
#: lh_config_t.tick_hz is a uint32 (firmware/include/lh_decoder.h): a larger rate would be
#: truncated on its way into C while Python divided by the original.
TICK_HZ_MAX = 2**32 - 1
#: One tick must resolve a sweep angle better than the stations' own noise: at 60 rev/s a
#: 1 MHz timer is 377 urad per tick, already 6x the 65 urad repeatability (lighthouse-v1.md).
TICK_HZ_MIN = 1_000_000
#: lh_config_t.counter_bits: 1..32 in C; below 16 bits a 1 MHz counter wraps in 65 ms, less
#: than two slot cycles, and frame times could not be unwrapped (pipeline.unwrap_ticks).
COUNTER_BITS_MIN, COUNTER_BITS_MAX = 16, 32
#: Frames are one cycle of up to four 1/120 s slots apart; unwrapping needs the counter to
#: move less than half its range between two frames, with dropouts: 0.1 s of margin.
HALF_WRAP_MIN_S = 0.1

# ---- channels and stations ---------------------------------------------------------------
#: The decoder's channel table (LH_MAX_CHANNELS in lh_decoder.h; a pulse record's channel is
#: a u8, so 300 would be stored as 44).
MAX_CHANNELS = int(_INFO["LH_MAX_CHANNELS"])
#: Stations a decoder separates in one slot group (LH_MAX_STATIONS in lh_decoder.h).
MAX_STATIONS = int(_INFO["LH_MAX_STATIONS"])
#: Flash positions in a slot group a station file may name (sync codes, lighthouse-v1.md).
STATION_INDEX_MAX = 7

# ---- geometry ----------------------------------------------------------------------------
#: A station further than this from the origin is not in a room: Valve specifies a 5 m
#: diagonal between two stations, and no photodiode detects a V1 sweep beyond ~10 m.
ROOM_MAX_M = 20.0
#: A node (one board and its photodiodes) worn on a body or mounted on the jig: photodiodes
#: lie within this of the node origin.
NODE_MAX_RADIUS_M = 1.0
#: Two photodiodes closer than this would be one package (the VBP104S is 4.5 x 4 mm,
#: Vishay datasheet): a rig with them is a typo.
PHOTODIODE_MIN_SPACING_M = 1e-3

# ---- angles and noise --------------------------------------------------------------------
#: A sweep angle is the rotor phase from the flash minus 90 deg, and the laser is on only
#: within the station's field of view (fov_phase_deg within [0, 180]): |angle| <= pi/2.
ANGLE_MAX_RAD = math.pi / 2
#: Angle noise (1 sigma): Yates 2015 gives ~65 urad; 0.1 rad (5.7 deg, 1500x) is already
#: meaningless for tracking.
ANGLE_SIGMA_MAX_RAD = 0.1
#: The estimator's likelihood width (--sigma-deg): the paper uses 2.5 deg; 90 deg is a flat
#: likelihood over the whole field of view.
SIGMA_DEG_MIN, SIGMA_DEG_MAX = 1e-6, 90.0

# ---- time ----------------------------------------------------------------------------------
#: A simulated run or motion: an hour of session.  (The twin holds ~1 kB per simulated
#: second per node of truth; a motion of 1e9 s would ask for ~900 GiB.)
RUN_SECONDS_MAX = 3600.0
#: Times in an angles, poses or truth file: a week of recording, in seconds.
TIME_MAX_S = 7 * 86400.0
#: stream --speed: 0 = as fast as possible; above 1000x real time pacing means nothing.
SPEED_MAX = 1000.0
#: Serial ports: 50 baud (the slowest standard rate) to 12 Mbaud (FTDI FT232H).
BAUD_MIN, BAUD_MAX = 50, 12_000_000
#: A receiver crystal's error: +-20..100 ppm for the parts in use (lighthouse-v1.md); 1000 ppm
#: (0.1%) is a broken oscillator, not a tolerance.
CLOCK_PPM_MAX = 1000.0
#: Counts given on the command line (measurements, trials, frames): memory stays bounded.
COUNT_MAX = 10_000_000
#: Seeds: numpy's SeedSequence takes any non-negative integer; keep them printable.
SEED_MAX = 2**63 - 1


def check_board(tick_hz, counter_bits, error) -> tuple[int, int]:
    """A capture timer's rate and width, validated; error(field, message) makes the exception.

    Raises what error() returns (an InputError naming the file) on a non-integer or a value
    outside the ranges above."""
    for name, v in (("tick_hz", tick_hz), ("counter_bits", counter_bits)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise error(name, f"expected an integer, got {v!r}")
    if not TICK_HZ_MIN <= tick_hz <= TICK_HZ_MAX:
        raise error("tick_hz", f"must be in [{TICK_HZ_MIN}, {TICK_HZ_MAX}] Hz (a uint32 timer "
                    f"that resolves a sweep), got {tick_hz}")
    if not COUNTER_BITS_MIN <= counter_bits <= COUNTER_BITS_MAX:
        raise error("counter_bits", f"must be in [{COUNTER_BITS_MIN}, {COUNTER_BITS_MAX}], "
                    f"got {counter_bits}")
    if 2 ** (counter_bits - 1) / tick_hz < HALF_WRAP_MIN_S:
        raise error("counter_bits", f"a {counter_bits}-bit counter at {tick_hz} Hz wraps every "
                    f"{2 ** counter_bits / tick_hz:.3g} s: too fast to unwrap frame times "
                    f"(needs >= {2 * HALF_WRAP_MIN_S:g} s)")
    return tick_hz, counter_bits


#: Upper bounds of the twin's error sources ([noise], [optics] of a scene; lower bound 0).
#: Each is far beyond the real part it models, so only a typo or a unit slip reaches it.
TWIN_MAX = {
    "sweep_angle_sigma_rad": ANGLE_SIGMA_MAX_RAD,
    "sync_jitter_s": 1e-4,                  # 100 us: a tenth of a sync pulse's width spread
    "station_position_sigma_m": 1.0,        # a survey a metre off is no survey
    "station_orientation_sigma_deg": 45.0,
    "photodiode_position_sigma_m": 0.01,    # PCB placement: 0.2 mm typical
    "jig_position_sigma_m": 0.1,            # jig fabrication: 2 mm (paper, V.A)
    "jig_angle_sigma_deg": 45.0,
    "beam_width_m": 1.0,                    # a fan a metre thick: no sweep at all
    "acceptance_half_angle_deg": 90.0,      # a photodiode sees at most a half space
    "sweep_width_min_s": 1e-3,              # a sweep pulse lasts us, a slot 8.3 ms
    "sweep_width_max_s": 1e-3,
    "sync_delay_max_s": 1e-3,
    "sync_width_short_s": 1e-3,
    "receiver_clock_ppm": CLOCK_PPM_MAX,
}
