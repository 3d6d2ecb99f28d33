#!/usr/bin/env python3
"""Drives a running `stpi-serve` with openpi's own client (`openpi-client` from PyPI), as a robot
or simulator would: the checks of `crates/stpi-cli/tests/serve.rs`, or a load run.

    python scripts/serve_client_check.py --port 8000 --api-key KEY checks --max-request-bytes N
    python scripts/serve_client_check.py --port 8000 --api-key KEY load --clients 4 --seconds 60

Observations use the LIBERO keys (`--observation libero`, the server's default). Every request
goes to 127.0.0.1, and the whole run is bounded by --deadline seconds. Prints one line per check
and exits non-zero on the first failure.
"""

import argparse
import signal
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
from openpi_client import msgpack_numpy
from openpi_client import websocket_client_policy
import websockets.sync.client

HOST = "127.0.0.1"


def observation(step=0, prompt="pick up the red block"):
    rng = np.random.default_rng(step)
    return {
        "observation/image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/wrist_image": rng.integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/state": rng.standard_normal(8).astype(np.float32),
        "prompt": prompt,
    }


def client(args):
    return websocket_client_policy.WebsocketClientPolicy(host=HOST, port=args.port, api_key=args.api_key)


def raw(args):
    """A plain websocket to send what openpi's client cannot; the metadata frame is read."""
    headers = {"Authorization": f"Api-Key {args.api_key}"} if args.api_key else None
    ws = websockets.sync.client.connect(
        f"ws://{HOST}:{args.port}", compression=None, max_size=None, additional_headers=headers
    )
    msgpack_numpy.unpackb(ws.recv(timeout=30))
    return ws


def check(condition, what):
    if not condition:
        print(f"FAIL: {what}", flush=True)
        sys.exit(1)


def check_reply(reply, meta, what):
    actions = reply["actions"]
    h, dims = meta["action_horizon"], meta["action_dim"]
    check(isinstance(actions, np.ndarray), f"{what}: actions is {type(actions)}")
    check(actions.shape == (h, dims) and actions.dtype == np.float32, f"{what}: actions {actions.shape} {actions.dtype}")
    check(np.isfinite(actions).all(), f"{what}: non-finite actions")
    k = meta["prompts"]
    check(len(reply["captions"]) == k, f"{what}: {len(reply['captions'])} captions")
    check(reply["boxes"].shape == (k, 6) and reply["durations"].shape == (k,), f"{what}: plan shapes")
    check(reply["server_timing"]["infer_ms"] > 0, f"{what}: server_timing {reply['server_timing']}")


def expect_error(policy, obs, phrase, what):
    try:
        policy.infer(obs)
    except RuntimeError as e:
        check(phrase in str(e), f"{what}: error {str(e)!r} lacks {phrase!r}")
        return
    check(False, f"{what}: no error")


def checks(args):
    url = f"http://{HOST}:{args.port}/healthz"
    with urllib.request.urlopen(url, timeout=10) as r:
        check(r.status == 200, f"/healthz answered {r.status}")
    print("ok: GET /healthz is 200", flush=True)
    if args.api_key:
        try:
            websockets.sync.client.connect(f"ws://{HOST}:{args.port}", open_timeout=10)
            check(False, "a client without the API key was let in")
        except websockets.exceptions.InvalidStatus as e:
            check(e.response.status_code == 401, f"without the key: {e}")
        print("ok: a client without the API key gets 401", flush=True)

    policy = client(args)
    meta = policy.get_server_metadata()
    check(meta["policy"] == "stpi" and meta["action_dim"] == 8, f"metadata {meta}")
    for i in range(20):
        reply = policy.infer(observation(i))
        check_reply(reply, meta, f"infer {i}")
        check(reply["plan_index"] == i, f"infer {i}: plan_index {reply['plan_index']}")
    print(f"ok: 20 sequential infers, actions {reply['actions'].shape} finite", flush=True)

    check(policy.infer({"reset": True}) == {"reset": True}, "reset reply")
    check(policy.infer(observation(0))["plan_index"] == 0, "plan_index after reset")
    check(policy.infer(dict(observation(1), reset=True))["plan_index"] == 0, "reset with an observation")
    print("ok: reset", flush=True)

    bad = [
        ("missing key", {k: v for k, v in observation().items() if k != "observation/image"},
         'observation key "observation/image" is missing'),
        ("missing prompt", {k: v for k, v in observation().items() if k != "prompt"},
         'observation key "prompt" is missing'),
        ("wrong shape", dict(observation(), **{"observation/image": np.zeros((224, 224), np.uint8)}),
         'observation key "observation/image": expected a uint8 image'),
        ("wrong dtype", dict(observation(), **{"observation/image": np.zeros((8, 8, 3), np.int32)}),
         "found <i4 array of shape [8, 8, 3]"),
        ("undecodable image", dict(observation(), **{"observation/image": b"not an image"}),
         'observation key "observation/image": expected a JPEG or PNG image'),
        ("NaN state", dict(observation(), **{"observation/state": np.full(8, np.nan, np.float32)}),
         'observation key "observation/state": expected finite numbers, found NaN at element 0'),
        ("prompt not a str", dict(observation(), prompt=3), 'observation key "prompt": expected a str'),
        ("not a dict", [1, 2, 3], "expected an observation dict"),
    ]
    for what, obs, phrase in bad:
        expect_error(policy, obs, phrase, what)
        check_reply(policy.infer(observation()), meta, f"after {what}")
        print(f"ok: {what} → error text, connection usable", flush=True)

    ws = raw(args)
    for what, frame, phrase in [
        ("not msgpack", b"\x92\x01", "not msgpack"),
        ("trailing bytes", msgpack_numpy.packb(observation()) + b"\x00", "1 bytes after the first value"),
        ("text frame", "hello", "expected a binary msgpack frame"),
    ]:
        ws.send(frame)
        answer = ws.recv(timeout=30)
        check(isinstance(answer, str) and phrase in answer, f"{what}: {answer!r}")
        ws.send(msgpack_numpy.packb(observation()))
        check(isinstance(ws.recv(timeout=60), bytes), f"after {what}")
        print(f"ok: {what} → error text, connection usable", flush=True)
    ws.close()

    ws = raw(args)
    ws.send(b"\x00" * (args.max_request_bytes + 1))
    answer = ws.recv(timeout=30)
    check(isinstance(answer, str) and "over the server's limit" in answer, f"oversize: {answer!r}")
    try:
        ws.recv(timeout=30)
        check(False, "oversize: the connection stayed open")
    except websockets.exceptions.ConnectionClosed as e:
        check(e.rcvd is not None and e.rcvd.code == 1009, f"oversize close: {e}")
    print("ok: a request over the limit is refused with a message, closed with 1009", flush=True)

    results = []

    def two(n):
        p = client(args)
        results.append([p.infer(observation(n * 10 + i)) for i in range(5)])

    threads = [threading.Thread(target=two, args=(n,)) for n in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    check(len(results) == 2, "two clients at once")
    for replies in results:
        check([r["plan_index"] for r in replies] == list(range(5)), "two clients: order")
        for r in replies:
            check_reply(r, meta, "two clients")
    print("ok: two clients at once", flush=True)

    ws = raw(args)
    ws.send(msgpack_numpy.packb(observation()))
    ws.close()
    # Also the rudest way: the socket torn down with a request in flight.
    ws = raw(args)
    ws.send(msgpack_numpy.packb(observation()))
    ws.socket.close()
    time.sleep(0.5)
    check_reply(client(args).infer(observation()), meta, "after a client left mid-request")
    check_reply(policy.infer(observation()), meta, "the first client, after all that")
    print("ok: clients that disconnect mid-request; the server answers the next client", flush=True)
    print("all checks passed", flush=True)


def load(args):
    meta = client(args).get_server_metadata()
    counts, failures = [0] * args.clients, []
    stop = time.monotonic() + args.seconds

    def run(n):
        try:
            p = client(args)
            i = 0
            while time.monotonic() < stop:
                reply = p.infer(observation(n * 100000 + i))
                check_reply(reply, meta, f"client {n} request {i}")
                if reply["plan_index"] != i:
                    failures.append(f"client {n}: request {i} answered as {reply['plan_index']}")
                    return
                i += 1
            counts[n] = i
        except Exception as e:  # noqa: BLE001 - reported below, the run fails
            failures.append(f"client {n}: {e!r}")

    started = time.monotonic()
    threads = [threading.Thread(target=run, args=(n,)) for n in range(args.clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.monotonic() - started
    check(not failures, "; ".join(failures))
    check(all(c > 0 for c in counts), f"a client got no answer: {counts}")
    print(
        f"ok: {args.clients} clients for {elapsed:.1f} s: {sum(counts)} requests ({counts}), "
        "every one answered, in order per client",
        flush=True,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--api-key")
    parser.add_argument("--deadline", type=float, default=600, help="seconds before the run is failed")
    sub = parser.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("checks")
    c.add_argument("--max-request-bytes", type=int, required=True, help="the server's limit")
    l = sub.add_parser("load")
    l.add_argument("--clients", type=int, default=4)
    l.add_argument("--seconds", type=float, default=60)
    args = parser.parse_args()

    def timeout(*_):
        print(f"FAIL: over the --deadline of {args.deadline} s", flush=True)
        sys.exit(1)

    signal.signal(signal.SIGALRM, timeout)
    signal.alarm(int(args.deadline))
    checks(args) if args.mode == "checks" else load(args)


if __name__ == "__main__":
    main()
