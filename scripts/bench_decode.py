#!/usr/bin/env python3
"""Frames/s of libdav1d through PyAV (and torchcodec, where it is installed) on one AV1 MP4
file, the counterpart of `stpi-bench decode`: the first N frames in order, pictures converted to
RGB (what a loader takes), with the decoder's thread count set to --threads (ffmpeg passes it
to dav1d as n_threads and leaves the frame delay to dav1d, which picks it from the threads).
Prints one JSON line; `scripts/bench_decode.sh` runs both sides and prints the ratio.

    scripts/bench_decode.py --video file-000.mp4 --frames 600 --threads 1
"""

import argparse
import json
import os
import statistics
import time

import av


def pyav_pass(path, frames, threads, rgb):
    """Frames/s of one pass through PyAV, converting each frame to RGB or not."""
    start = time.perf_counter()
    with av.open(path) as container:
        stream = container.streams.video[0]
        stream.codec_context.thread_count = threads
        n = 0
        for frame in container.decode(stream):
            if rgb:
                frame.to_ndarray(format="rgb24")
            n += 1
            if n == frames:
                break
    return n / (time.perf_counter() - start), stream.codec_context.codec.name


def torchcodec_pass(path, frames, threads):
    """Frames/s of one pass through torchcodec (RGB out), or None where it cannot run."""
    try:
        from torchcodec.decoders import VideoDecoder
    except ImportError:
        return None
    start = time.perf_counter()
    decoder = VideoDecoder(path, num_ffmpeg_threads=threads, device="cpu")
    n = min(frames, decoder.metadata.num_frames)
    # In chunks, as `stpi-bench decode` asks, so memory stays flat.
    for first in range(0, n, 32):
        decoder.get_frames_in_range(first, min(first + 32, n))
    return n / (time.perf_counter() - start)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--video", required=True)
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--passes", type=int, default=3)
    a = p.parse_args()
    if min(a.frames, a.threads, a.passes) < 1:
        p.error("--frames, --threads and --passes must be at least 1")
    rgb, yuv, tc = [], [], []
    codec = None
    # Interleaved, so that a loaded machine slows each alike.
    for _ in range(a.passes):
        fps, codec = pyav_pass(a.video, a.frames, a.threads, True)
        rgb.append(fps)
        yuv.append(pyav_pass(a.video, a.frames, a.threads, False)[0])
        tc.append(torchcodec_pass(a.video, a.frames, a.threads))
    print(json.dumps({
        "impl": "pyav",
        "av_version": av.__version__,
        "decoder": codec,
        "video": a.video,
        "frames": a.frames,
        "decoder_threads": a.threads,
        "passes": a.passes,
        "rgb_frames_per_s": statistics.median(rgb),
        "decode_only_frames_per_s": statistics.median(yuv),
        "torchcodec_rgb_frames_per_s": None if None in tc else statistics.median(tc),
        "loadavg_1m": os.getloadavg()[0],
    }))


if __name__ == "__main__":
    main()
