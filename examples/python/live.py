#!/usr/bin/env python3
"""Watch a running pixelstage run from Python over iceoryx2 shared memory.

Subscribes to the servo loop's telemetry and to the camera's frames of run
RUN_ID (see `pixelstage status`) and prints one JSON line per message: each
telemetry sample's tick, commanded and true position and tracking error, and
each frame's header with statistics of its pixels, read through a numpy view
of the shared-memory sample itself (no copy; the line says so by comparing
the view's address with the sample's). A last line sums up what was seen.

    python3 -m venv .venv && .venv/bin/pip install -r examples/python/requirements.txt
    cargo run --release -- run --clock realtime --duration 30 --run-id demo &
    .venv/bin/python examples/python/live.py --run-id demo --telemetry 200 --frames 5

The message layouts below mirror interfaces/src/msg.rs (`#[repr(C)]` structs);
iceoryx2 refuses to open a service whose type name, size or alignment differ,
so a layout that drifted from the Rust one fails loudly instead of misreading.
"""

import argparse
import ctypes
import json
import math
import sys
import time

import iceoryx2 as iox2
import numpy as np

U64, U32, F64 = ctypes.c_uint64, ctypes.c_uint32, ctypes.c_double


class Stamp(ctypes.Structure):
    """interfaces/src/msg.rs `Stamp`: times on the run's time base, ns."""

    _fields_ = [
        ("t_ns", U64),
        ("pub_ns", U64),
        ("seq", U64),
        ("generation", U32),
        ("reserved", U32),
    ]


class Telemetry(ctypes.Structure):
    """interfaces/src/msg.rs `Telemetry`: one servo tick (positions in um)."""

    _fields_ = [("stamp", Stamp)]
    _fields_ += [
        (f"{name}_{axis}_{unit}", F64)
        for name, unit in [
            ("cmd", "um"),
            ("true", "um"),
            ("meas", "um"),
            ("enc", "um"),
            ("ctrl_err", "um"),
            ("u", "v"),
        ]
        for axis in "xy"
    ]
    _fields_ += [
        (name, U64)
        for name in [
            "measurements",
            "rejected",
            "missed_ticks",
            "watchdog",
            "watchdog_ticks",
            "tick_late_ns",
            "models_adopted",
            "meas_generation",
            "stale_generation",
            "bad_setpoints",
        ]
    ]
    _fields_ += [("plant_state", F64 * 10)]

    @staticmethod
    def type_name():
        return "pixelstage::Telemetry"


class FrameHeader(ctypes.Structure):
    """interfaces/src/msg.rs `FrameHeader`: the user header of a frame sample."""

    _fields_ = [
        ("stamp", Stamp),
        ("exposure_ns", U64),
        ("width", U32),
        ("height", U32),
        ("stride", U32),
        ("format", U32),
        ("display_x_um", F64),
        ("display_y_um", F64),
        ("display_seq", U64),
    ]

    @staticmethod
    def type_name():
        return "pixelstage::FrameHeader"


def node_of_run(run_id):
    """A node in the run's own iceoryx2 domain (file prefix `pxs_<run id>_`)."""
    config = iox2.config.default()
    config.global_cfg.prefix = iox2.FileName.new(f"pxs_{run_id}_")
    return iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)


def open_service(node, run_id, path, payload, header=None):
    name = iox2.ServiceName.new(f"pixelstage/{run_id}/{path}")
    builder = node.service_builder(name).publish_subscribe(payload)
    if header is not None:
        builder = builder.user_header(header)
    try:
        return builder.open()
    except Exception as e:  # iceoryx2 raises its own exception types
        sys.exit(f"error: cannot open {path} of run {run_id}: {e!r} (is the run going?)")


def telemetry_line(t):
    err = math.hypot(t.cmd_x_um - t.true_x_um, t.cmd_y_um - t.true_y_um)
    return {
        "channel": "telemetry",
        "seq": t.stamp.seq,
        "t_s": t.stamp.t_ns * 1e-9,
        "generation": t.stamp.generation,
        "cmd_um": [t.cmd_x_um, t.cmd_y_um],
        "true_um": [t.true_x_um, t.true_y_um],
        "error_um": err if math.isfinite(err) else None,
        "watchdog": t.watchdog,
    }


def frame_line(sample):
    h = sample.user_header().contents
    pixels = sample.payload()
    # The frame as a numpy array over the shared-memory sample: no copy.
    flat = np.frombuffer(pixels.as_memory_view(), dtype=np.uint8)
    image = flat[: h.stride * h.height].reshape(h.height, h.stride)[:, : h.width]
    zero_copy = image.ctypes.data == sample.payload_ptr
    row, col = np.unravel_index(int(np.argmax(image)), image.shape)
    line = {
        "channel": "frames",
        "seq": h.stamp.seq,
        "t_s": h.stamp.t_ns * 1e-9,
        "width": h.width,
        "height": h.height,
        "stride": h.stride,
        "format": h.format,
        "mean_dn": float(image.mean()),
        "max_dn": int(image.max()),
        "brightest_px": [int(col), int(row)],
        "display_um": [h.display_x_um, h.display_y_um],
        "zero_copy": bool(zero_copy),
    }
    del image, flat
    return line


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-id", required=True, help="the run (see `pixelstage status`)")
    ap.add_argument("--telemetry", type=int, default=100, help="telemetry samples to print")
    ap.add_argument("--frames", type=int, default=3, help="frames to print")
    ap.add_argument("--timeout", type=float, default=20.0, help="give up after this many s")
    a = ap.parse_args()
    if not (0 <= a.telemetry <= 10_000_000 and 0 <= a.frames <= 1_000_000):
        sys.exit("error: --telemetry must be 0 to 1e7 and --frames 0 to 1e6")
    if not (0 < a.timeout <= 86_400):
        sys.exit("error: --timeout must be within (0, 86400] s")

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = node_of_run(a.run_id)
    tel = open_service(node, a.run_id, "motion/telemetry", Telemetry)
    frames = open_service(
        node, a.run_id, "vision/frames", iox2.Slice[ctypes.c_uint8], FrameHeader
    )
    tel_sub = tel.subscriber_builder().create()
    frame_sub = frames.subscriber_builder().create()

    seen_t, seen_f, copies = 0, 0, 0
    t_first, t_last = None, None
    deadline = time.monotonic() + a.timeout
    while (seen_t < a.telemetry or seen_f < a.frames) and time.monotonic() < deadline:
        got = False
        while True:
            s = tel_sub.receive()
            if s is None:
                break
            got = True
            t = s.payload().contents
            if seen_t < a.telemetry:
                line = telemetry_line(t)
                t_first = line["t_s"] if t_first is None else t_first
                t_last = line["t_s"]
                print(json.dumps(line))
                seen_t += 1
            s.delete()
        while True:
            s = frame_sub.receive()
            if s is None:
                break
            got = True
            if seen_f < a.frames:
                line = frame_line(s)
                copies += 0 if line["zero_copy"] else 1
                print(json.dumps(line))
                seen_f += 1
            s.delete()
        if not got:
            time.sleep(0.001)
    summary = {
        "summary": True,
        "telemetry": seen_t,
        "frames": seen_f,
        "frames_copied": copies,
        "telemetry_span_s": (t_last - t_first) if t_first is not None else 0.0,
    }
    print(json.dumps(summary))
    sys.stdout.flush()
    if seen_t < a.telemetry or seen_f < a.frames:
        sys.exit(f"error: saw {seen_t} telemetry samples and {seen_f} frames in {a.timeout} s")


if __name__ == "__main__":
    main()
