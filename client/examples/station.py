#!/usr/bin/python3
"""A station script: streams a calibration session file (SPEC §12 JSON Lines, plain or .gz) to astrocal-server
over gRPC, finishes the session and prints the stored calibration.

Debian 12 packages: python3-grpcio, python3-protobuf (run with /usr/bin/python3). The Python stubs are generated
by the build (build/release/proto/python); point --stubs at that folder (the .deb installs them beside this
script, /usr/share/astrocal/python, where --stubs defaults to).

    /usr/bin/python3 client/examples/station.py --stubs build/release/proto/python \
        --server 127.0.0.1:50051 session.jsonl.gz

With a server that has TLS and tokens (issue 12), as `astrocal stream` takes them:
    ASTROCAL_TOKEN=... station.py --stubs ... --server localhost:50051 --ca ca.pem \
        [--cert station.pem --key station.key] session.jsonl.gz
(--token TOKEN, default $ASTROCAL_TOKEN, is sent as "authorization: Bearer TOKEN" with every call; --ca turns
TLS on; --cert and --key, both or neither, are the client certificate for mutual TLS.)

Exit codes follow `astrocal stream`: 0 stored, 2 condition failed, 3 bad input or options, 4 server
unreachable or TLS handshake failed, 5 not converged, 6 refused (UNAUTHENTICATED or PERMISSION_DENIED).
"""
import argparse
import gzip
import hashlib
import json
import math
import os
import sys

DEG = math.pi / 180.0                 # as the C++ reader converts (x * kDegToRad)
ARCSEC = math.pi / (180.0 * 3600.0)


def read_session(path):
    """The header, the epochs (time order) and the IMU samples {k: (x, y, z)} of a session file."""
    opener = gzip.open if open(path, "rb").read(2) == b"\x1f\x8b" else open
    header, epochs, samples = None, [], {}
    with opener(path, "rt", encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            if not line.strip():
                continue
            record = json.loads(line)
            kind = record.get("type")
            if kind == "header":
                header = record
            elif kind == "epoch":
                epochs.append(record)
            elif kind == "imu":
                for i, rho in enumerate(record["rho_rad"]):
                    samples[record["k"] + i] = rho
            elif kind in ("truth", "end"):
                continue
            else:
                raise ValueError(f"line {line_no}: unknown record type {kind!r}")
    if header is None:
        raise ValueError("no header record")
    return header, epochs, samples


def to_proto_header(pb, h):
    """SPEC §12 interface units → the service's SI units."""
    site, imu = h["site"], h["imu"]
    out = pb.SessionHeader(serial=h["serial"], t0_utc=h["t0_utc"])
    out.site.latitude_rad = site["latitude_deg"] * DEG
    out.site.longitude_rad = site["longitude_deg"] * DEG
    out.site.height_m = site["height_m"]
    if "refractive_index" in site:
        out.site.refractive_index = site["refractive_index"]
    out.imu.period_s = imu["period_s"]
    out.imu.t_imu0_s = imu["t_imu0_s"]
    out.imu.sigma_misalignment_rad = imu["sigma_misalignment_arcsec"] * ARCSEC
    out.imu.sigma_scale_factor = imu["sigma_scale_factor"]
    out.imu.arw_rad_per_sqrt_s = imu["arw_deg_per_sqrt_h"] * DEG / 60.0
    out.imu.sigma_bias_rad_per_s = imu["sigma_bias_deg_per_h"] * DEG / 3600.0
    for c in h["cameras"]:
        cam = out.cameras.add(id=c["id"], sigma_star_rad=c["sigma_star_arcsec"] * ARCSEC)
        cam.alpha_rad.extend(a * DEG for a in c["alpha_deg"])
        cam.alpha_cov_rad2.extend(v * (ARCSEC * ARCSEC) for row in c["alpha_cov_arcsec2"] for v in row)
    return out


def to_proto_epoch(pb, e, cameras):
    out = pb.Epoch(n=e["n"], t_s=e["t_s"])
    if "enu_deg" in e:
        out.enu_rad.extend(a * DEG for a in e["enu_deg"])
    for s in e["stars"]:
        sigma = s.get("sigma_arcsec", cameras[s["camera"]]["sigma_star_arcsec"])
        star = out.stars.add(camera=s["camera"], sigma_rad=sigma * ARCSEC, hip=s.get("hip", 0))
        star.b.extend(s["b"])
        star.r.extend(s["r"])
    return out


def packets(pb, header, epochs, samples, per_packet):
    """Packets in time order: each epoch goes before the IMU sample that closes its interval (SPEC §12)."""
    period, t0 = header["imu"]["period_s"], header["imu"]["t_imu0_s"]
    cameras = {c["id"]: c for c in header["cameras"]}
    current, count, e, prev_k = pb.IngestRequest(), 0, 0, None
    for k in sorted(samples):
        t = t0 + k * period
        if (e < len(epochs) and epochs[e]["t_s"] < t) or count >= per_packet or (prev_k is not None and k != prev_k + 1):
            if count or len(current.epochs):
                yield current
            current, count = pb.IngestRequest(), 0
            while e < len(epochs) and epochs[e]["t_s"] < t:
                current.epochs.append(to_proto_epoch(pb, epochs[e], cameras))
                e += 1
        if count == 0:
            current.imu.first_k = k
        current.imu.rho_rad.extend(samples[k])
        count += 1
        prev_k = k
    while e < len(epochs):
        current.epochs.append(to_proto_epoch(pb, epochs[e], cameras))
        e += 1
    if count or len(current.epochs):
        yield current


class Parser(argparse.ArgumentParser):
    """Usage errors are bad input (exit 3), as for `astrocal`; argparse's own 2 means 'condition failed' here."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(3, f"station.py: {message}\n")


def read_pem(flag, path):
    """The bytes of a PEM file given with `flag`; ValueError naming both when it cannot be read or is not PEM."""
    try:
        with open(path, "rb") as f:
            data = f.read(1 << 20)
    except OSError as error:
        raise ValueError(f"{flag} {path}: cannot read it ({error.strerror})") from None
    if b"-----BEGIN " not in data:
        raise ValueError(f"{flag} {path}: not a PEM file")
    return data


def channel_credentials(grpc, args):
    """None without TLS; else grpc.ssl_channel_credentials from --ca, --cert and --key."""
    if (args.cert is None) != (args.key is None):
        raise ValueError("--cert and --key go together: give the client certificate and its key, or neither")
    if args.ca is None and args.cert is None:
        return None
    return grpc.ssl_channel_credentials(
        root_certificates=read_pem("--ca", args.ca) if args.ca else None,
        private_key=read_pem("--key", args.key) if args.key else None,
        certificate_chain=read_pem("--cert", args.cert) if args.cert else None)


def main():
    parser = Parser(description=__doc__.splitlines()[0])
    parser.add_argument("file")
    parser.add_argument("--server", default="127.0.0.1:50051",
                        help="HOST:PORT, or several separated by commas: the next is tried when one cannot be reached")
    here = os.path.dirname(os.path.abspath(__file__))  # the package installs the stubs beside the script
    parser.add_argument("--stubs", default=here,
                        help="folder with astrocal/v1/calibration_pb2*.py (default: this script's folder, where "
                             "the astrocal package installs them: /usr/share/astrocal/python)")
    parser.add_argument("--samples-per-packet", type=int, default=2000)
    parser.add_argument("--token", default=os.environ.get("ASTROCAL_TOKEN", ""),
                        help="bearer token (default: $ASTROCAL_TOKEN, which keeps it out of the process list)")
    parser.add_argument("--ca", help="PEM of the CA that signed the server's certificate: turns TLS on")
    parser.add_argument("--cert", help="PEM client certificate for mutual TLS (with --key)")
    parser.add_argument("--key", help="PEM private key of --cert")
    parser.add_argument("--connect-timeout-s", type=float, default=5.0)
    args = parser.parse_args()
    sys.path.insert(0, args.stubs)
    import grpc  # noqa: E402
    from astrocal.v1 import calibration_pb2 as pb, calibration_pb2_grpc as rpc  # noqa: E402

    token = args.token.strip()
    if any(c <= " " or c > "~" for c in token):
        print("station.py: the token (--token or ASTROCAL_TOKEN) must be printable ASCII without spaces",
              file=sys.stderr)
        return 3
    try:
        credentials = channel_credentials(grpc, args)
    except ValueError as error:
        print(f"station.py: {error}", file=sys.stderr)
        return 3
    try:
        header, epochs, samples = read_session(args.file)
    except (OSError, ValueError, KeyError) as error:
        print(f"station.py: {args.file}: {error}", file=sys.stderr)
        return 3
    # Every call carries the token (the one place it is added).
    metadata = [("authorization", "Bearer " + token)] if token else []
    key = header["serial"] + "-py-" + hashlib.sha256(open(args.file, "rb").read()).hexdigest()[:16]
    # --server A,B,C: nodes on one database (issue 15). When the node in use cannot be reached, or goes away
    # mid-stream, the next is tried; OpenSession with the same key there resumes after what is stored.
    addresses = [a.strip() for a in args.server.split(",")]
    if not all(addresses):
        print(f"station.py: --server {args.server!r}: an empty address (several are separated by commas)",
              file=sys.stderr)
        return 3
    start, failures = 0, 0
    while True:
        channel, start = connect(grpc, args, credentials, addresses, start)
        if channel is None:
            return 4
        try:
            return stream(grpc, pb, rpc.CalibrationServiceStub(channel), metadata, header, epochs, samples,
                          key, args.samples_per_packet)
        except grpc.RpcError as error:
            failures += 1
            if error.code() != grpc.StatusCode.UNAVAILABLE or failures > 2 * len(addresses):
                return fail(grpc, error, token)
            print(f"station.py: the server at {addresses[start]} went away ({error.details()}): trying again"
                  + (" with the next" if len(addresses) > 1 else ""), file=sys.stderr)
            start = (start + 1) % len(addresses)


def connect(grpc, args, credentials, addresses, start):
    """A channel to the first of the addresses (from `start` on) that answers, and its index; None if none."""
    options = [("grpc.max_receive_message_length", 64 << 20)]
    each_s = args.connect_timeout_s if len(addresses) == 1 else max(0.5, args.connect_timeout_s / len(addresses))
    for i in range(len(addresses)):
        at = (start + i) % len(addresses)
        channel = (grpc.secure_channel(addresses[at], credentials, options) if credentials
                   else grpc.insecure_channel(addresses[at], options))
        try:
            grpc.channel_ready_future(channel).result(timeout=each_s)
            if len(addresses) > 1:
                print(f"station.py: connected to {addresses[at]}", file=sys.stderr)
            return channel, at
        except grpc.FutureTimeoutError:
            channel.close()
            hint = (" (or the TLS handshake failed: is the server's certificate signed by --ca, and does it want "
                    "a client certificate, --cert and --key?)" if credentials else "")
            print(f"station.py: cannot reach the server at {addresses[at]} within {each_s:g} s{hint}",
                  file=sys.stderr)
    return None, start


def stream(grpc, pb, stub, metadata, header, epochs, samples, key, samples_per_packet):
    """Opens (or resumes) the session, sends what the server has not stored, finishes; the exit code. A failed
    call raises grpc.RpcError."""
    opened = stub.OpenSession(pb.OpenSessionRequest(header=to_proto_header(pb, header), session_key=key),
                              metadata=metadata)
    if opened.state == pb.CANCELLED:
        print(f"station.py: session {opened.session_id} was cancelled: it takes no more data", file=sys.stderr)
        return 3
    # Resume after what the server has stored (its last sample and epoch), whatever packet size sent it.
    if opened.HasField("last_sample_k"):
        samples = {k: v for k, v in samples.items() if k > opened.last_sample_k}
    if opened.HasField("last_epoch_n"):
        epochs = [e for e in epochs if e["n"] > opened.last_epoch_n]
    all_packets = list(packets(pb, header, epochs, samples, samples_per_packet))
    for seq, p in enumerate(all_packets, opened.last_acknowledged_sequence + 1):
        p.sequence, p.session_id = seq, opened.session_id

    def pending():
        yield from all_packets if opened.state == pb.OPEN else []

    acked = opened.last_acknowledged_sequence
    for ack in stub.Ingest(pending(), metadata=metadata):
        acked = ack.acknowledged_sequence
    print(f"station.py: {acked} packets acknowledged", file=sys.stderr)
    cal = stub.FinishSession(pb.FinishSessionRequest(session_id=opened.session_id), metadata=metadata)
    print(cal.calibration_json)
    return 0


def fail(grpc, error, token):
    """Says what the server answered (and what to do when it refused the caller); the exit code."""
    print(f"station.py: {error.code().name}: {error.details()}", file=sys.stderr)
    if error.code() == grpc.StatusCode.UNAUTHENTICATED:
        print("station.py: " + ("the server wants a token: pass --token TOKEN or set ASTROCAL_TOKEN" if not token
                                else "the server does not accept this token (--token or ASTROCAL_TOKEN)"),
              file=sys.stderr)
    elif error.code() == grpc.StatusCode.PERMISSION_DENIED:
        print("station.py: this token's role may not do this: a station needs a token of role station (or admin)",
              file=sys.stderr)
    return {grpc.StatusCode.FAILED_PRECONDITION: 2, grpc.StatusCode.INVALID_ARGUMENT: 3,
            grpc.StatusCode.NOT_FOUND: 3, grpc.StatusCode.ALREADY_EXISTS: 3,
            grpc.StatusCode.RESOURCE_EXHAUSTED: 3, grpc.StatusCode.UNAVAILABLE: 4,
            grpc.StatusCode.DEADLINE_EXCEEDED: 4, grpc.StatusCode.ABORTED: 5,
            grpc.StatusCode.UNAUTHENTICATED: 6, grpc.StatusCode.PERMISSION_DENIED: 6}.get(error.code(), 1)


if __name__ == "__main__":
    sys.exit(main())
