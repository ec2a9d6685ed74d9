"""ros/transport_loss.py: images lost in transport, estimated from camera_info."""
from __future__ import annotations

from acesel_ros.ros.transport_loss import TransportLoss


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _stream(loss, clock, n, keep, rate=10.0, image_stamp=lambda s: s):
    """n frames at `rate`: camera_info always, the image where keep(i)."""
    for i in range(n):
        stamp = 1_000_000_000 * i + 7
        loss.on_info(stamp)
        if keep(i):
            loss.on_image(image_stamp(stamp))
        clock.t += 1.0 / rate
        if i % 10 == 9:
            loss.check()


def test_every_image_arrives_nothing_lost():
    clock = Clock()
    loss = TransportLoss(clock=clock)
    _stream(loss, clock, 60, lambda i: True)
    clock.t += 2
    r = loss.check()
    assert r.paired and r.lost_total == 0 and r.lost_fraction == 0 and not r.lossy


def test_withheld_images_are_counted_by_stamp():
    clock = Clock()
    loss = TransportLoss(clock=clock)
    _stream(loss, clock, 60, lambda i: i % 3 == 0)  # 20 of 60 arrive
    r = loss.check()
    assert r.paired and r.lossy
    assert 30 <= r.lost_total < 40  # the last second's are still within the grace time
    assert abs(r.lost_fraction - 2 / 3) < 0.1
    assert abs(r.info_rate_hz - 10.0) < 0.5 and abs(r.image_rate_hz - 3.3) < 0.5
    clock.t += 2
    assert loss.check().lost_total == 40


def test_unpaired_stamps_fall_back_to_counts():
    clock = Clock()
    loss = TransportLoss(clock=clock)
    _stream(loss, clock, 50, lambda i: i % 2 == 0, image_stamp=lambda s: s + 1)
    r = loss.check()
    assert not r.paired and r.lost_total == 25 and r.lossy
    # a camera_info republished at its own, lower rate: images outnumber it, nothing lost
    clock2 = Clock()
    slow = TransportLoss(clock=clock2)
    for i in range(50):
        slow.on_image(i)
        if i % 10 == 0:
            slow.on_info(10_000 + i)
        clock2.t += 0.1
    r2 = slow.check()
    assert r2.lost_total == 0 and not r2.lossy


def test_too_few_frames_never_warn():
    clock = Clock()
    loss = TransportLoss(clock=clock)
    _stream(loss, clock, 3, lambda i: False)
    clock.t += 2
    assert not loss.check().lossy
