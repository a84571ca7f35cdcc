"""Session detection and link counters of the EGM endpoint (numbers in, no sockets)."""

from drivers.abb_egm.codec import RobotDatagram
from drivers.abb_egm.session import LinkState
from hilmsg.robot import MciState

MS = 1_000_000


def dg(seqno, mci=MciState.RUNNING):
    return RobotDatagram(seqno=seqno, tm_ms=0, mci=mci)


def arrive(link, d, rx_ns):
    return link.arrive(d.seqno, d.mci, rx_ns)


def feed(link, seqnos, t0=0, step=4 * MS):
    kinds = []
    for i, s in enumerate(seqnos):
        kinds.append(arrive(link, dg(s), t0 + i * step).kind)
    return kinds


def test_first_datagram_opens_a_session_and_motion():
    link = LinkState()
    a = arrive(link, dg(0), 0)
    assert a.kind == "session" and a.motion_start and link.session == 1 and link.motion == 1


def test_loss_duplicates_and_reordering_are_not_sessions():
    link = LinkState()
    kinds = feed(link, [0, 1, 2, 4, 3, 5, 5, 9])
    assert kinds == ["session", "new", "new", "new", "late", "new", "dup", "new"]
    assert link.session == 1
    assert (link.total("lost"), link.total("duplicates"), link.total("reordered")) == (3, 1, 1)


def test_seqno_wrap_is_not_a_session():
    link = LinkState()
    kinds = feed(link, [2**32 - 2, 2**32 - 1, 0, 1])
    assert kinds == ["session", "new", "new", "new"] and link.session == 1


def test_a_restarted_counter_is_a_new_session():
    link = LinkState()
    feed(link, range(500))
    assert arrive(link, dg(0), 500 * 4 * MS).kind == "session"
    assert link.session == 2
    assert link.next_seqno() == 0 and link.next_seqno() == 1  # the sensor's counter restarts too


def test_a_short_session_restarting_after_a_pause_is_seen():
    link = LinkState(session_gap_s=0.2)
    feed(link, range(10))
    # seqno 3 would be a duplicate, but the robot was silent for 0.5 s: a RAPID restart.
    assert arrive(link, dg(3), 40 * MS + 500 * MS).kind == "session"


def test_zero_again_is_a_restart_even_without_a_pause():
    link = LinkState()
    feed(link, range(40))
    assert arrive(link, dg(0), 40 * 4 * MS).kind == "session"  # 0 was still in the recent set
    assert link.total("duplicates") == 0


def test_a_duplicate_or_late_zero_early_in_a_session_is_not_a_restart():
    link = LinkState()
    feed(link, [1, 2, 3])
    assert arrive(link, dg(0), 12 * MS).kind == "late"
    assert arrive(link, dg(0), 16 * MS).kind == "dup"
    assert link.session == 1


def test_motion_start_on_mci_entering_running():
    link = LinkState()
    arrive(link, dg(0, MciState.STOPPED), 0)
    assert link.motion == 0
    assert arrive(link, dg(1, MciState.RUNNING), 4 * MS).motion_start
    assert not arrive(link, dg(2, MciState.RUNNING), 8 * MS).motion_start
    assert link.motion == 1


def test_sensor_tm_is_milliseconds_since_the_session_started():
    link = LinkState()
    arrive(link, dg(0), 1_000 * MS)
    assert link.tm_ms(1_250 * MS) == 250


def test_totals_add_up_over_sessions():
    link = LinkState()
    feed(link, [0, 1, 3])
    arrive(link, dg(0), 10_000 * MS)
    arrive(link, dg(2), 10_004 * MS)
    assert link.total("lost") == 2 and link.session == 2
    assert 0 < link.loss_ratio < 1


def test_each_fresh_datagram_says_how_many_robot_cycles_it_covers():
    # Its seqno advance since the last fresh one (1..4), whatever its arrival time: the
    # streamer limits the change of the speed reference over those cycles.
    link = LinkState()
    times = [0, 4, 14, 15, 20, 24, 48, 52]  # ms: late, bunched, a long gap
    seqnos = [0, 1, 3, 4, 5, 4, 30, 31]  # one lost; a duplicate; a jump of 25
    got = [
        (a.kind, a.cycles)
        for a in (arrive(link, dg(s), t * MS) for s, t in zip(seqnos, times, strict=True))
    ]
    assert got == [
        ("session", 1),
        ("new", 1),
        ("new", 2),
        ("new", 1),
        ("new", 1),
        ("dup", 1),
        ("new", 4),
        ("new", 1),
    ]
