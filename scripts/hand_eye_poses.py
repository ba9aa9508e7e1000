"""Reads the `/aod/command` channel of two AOD recordings with Foxglove's MCAP reader (the `mcap`
package from PyPI; AOD's code is not used) and prints, as JSON, how the commanded TCP poses and
the camera poses they put the camera at (TCP · hand-eye) compare step by step.

Usage: python hand_eye_poses.py MOUNTED.mcap AT_FLANGE.mcap TX TY TZ RX RY RZ
(the hand-eye transform of the first recording: translation, metres; rotation vector, radians)
"""

import json
import math
import sys

from mcap.reader import make_reader


def commands(path):
    out = []
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["/aod/command"]):
            c = json.loads(msg.data)
            if c["stop"] == 0:
                out.append(((c["row"], c["col"]), c["pose"]))
    return out


def rotation(rv):
    """The rotation matrix of a rotation vector (Rodrigues)."""
    angle = math.sqrt(sum(v * v for v in rv))
    if angle < 1e-12:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    kx, ky, kz = (v / angle for v in rv)
    c, s, t = math.cos(angle), math.sin(angle), 1.0 - math.cos(angle)
    return [
        [c + kx * kx * t, kx * ky * t - kz * s, kx * kz * t + ky * s],
        [ky * kx * t + kz * s, c + ky * ky * t, ky * kz * t - kx * s],
        [kz * kx * t - ky * s, kz * ky * t + kx * s, c + kz * kz * t],
    ]


def camera_position(pose, he_t):
    r = rotation(pose[3:])
    return [pose[i] + sum(r[i][j] * he_t[j] for j in range(3)) for i in range(3)]


def dist(a, b):
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def main(mounted, flange, he):
    m, f = commands(mounted), commands(flange)
    n = min(len(m), len(f))
    same = all(m[i][0] == f[i][0] for i in range(n))
    tcp = [dist(m[i][1][:3], f[i][1][:3]) for i in range(n)]
    cam = [dist(camera_position(m[i][1], he[:3]), f[i][1][:3]) for i in range(n)]
    print(json.dumps({
        "commands": [len(m), len(f)],
        "same_viewpoints": same,
        "offset_m": dist(he[:3], [0.0, 0.0, 0.0]),
        "tcp_apart_m": {"min": min(tcp), "max": max(tcp)},
        "camera_apart_m": {"max": max(cam)},
    }, indent=2))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], [float(v) for v in sys.argv[3:9]])
