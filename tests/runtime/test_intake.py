"""Turning what the readers saw into the loop's view: damage on a line starts and ends as events."""

from asvops.runtime.intake import LineWatch


def test_line_watch_reports_damage_once_and_the_clean_line_after_a_quiet_spell():
    w = LineWatch("GPS", quiet_s=2.0)
    counts = {"accepted": 0, "checksum": 0, "garbage": 0}
    events = []
    for k in range(100):  # 10 Hz; bad checksums between 2 s and 4 s, then clean
        t = k * 0.1
        counts["accepted"] += 1
        if 2.0 <= t < 4.0 and k % 3 == 0:
            counts["checksum"] += 1
        ev = w.update(t, dict(counts))
        if ev:
            events.append((round(t, 1), ev))
    assert len(events) == 2, events
    (t0, (lvl0, text0)), (t1, (lvl1, text1)) = events
    assert lvl0 == "warning" and "checksum 1" in text0 and 2.0 <= t0 < 2.3
    rejected = sum(1 for k in range(100) if 2.0 <= k * 0.1 < 4.0 and k % 3 == 0)
    assert lvl1 == "info" and f"checksum {rejected}" in text1 and 5.7 <= t1 <= 6.1


def test_line_watch_is_quiet_on_a_clean_line_and_on_the_first_call():
    w = LineWatch("compass")
    assert w.update(0.0, {"checksum": 7}) is None  # history before the loop started is not news
    assert all(w.update(0.1 * k, {"checksum": 7}) is None for k in range(1, 50))
