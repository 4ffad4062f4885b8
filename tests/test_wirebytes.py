"""The ``ss -tinpH`` parser and the per-edge attribution, on captured text."""

from __future__ import annotations

from fdo.net.wirebytes import Socket, agent_links, parse_ss, per_edge, sent_per_process

# Captured from `ss -tinpH state established` on this machine (two agents joined by one TCP
# link, and one of them connected to a router), counter lines shortened; ss writes a header
# line per socket and its counters on the next, indented by a tab.
CAPTURED = """\
0      0      127.0.0.1:45059 127.0.0.1:58300 users:(("python",pid=15979,fd=13))
\t bbr wscale:10,10 rto:212 bytes_sent:4551 bytes_acked:4551 bytes_received:4348
0      0      127.0.0.1:58300 127.0.0.1:45059 users:(("python",pid=15982,fd=14))
\t bbr wscale:10,10 rto:208 bytes_sent:4348 bytes_retrans:49 bytes_acked:4568 bytes_received:4551
0      0      127.0.0.1:56466 127.0.0.1:7447 users:(("python",pid=15979,fd=23))
\t bbr wscale:10,10 rto:204 bytes_sent:4318 bytes_acked:4319 bytes_received:82600
0      0      [::1]:7447 [::1]:40000 users:(("zenohd",pid=77,fd=5))
\t cubic wscale:7,7 rto:204 mss:32768 cwnd:10 bytes_received:12
"""


def test_parse_ss_reads_addresses_pids_and_counters() -> None:
    socks = parse_ss(CAPTURED)
    assert socks == [
        Socket("127.0.0.1:45059", "127.0.0.1:58300", 15979, 4551, 4348),
        Socket("127.0.0.1:58300", "127.0.0.1:45059", 15982, 4348, 4551),
        Socket("127.0.0.1:56466", "127.0.0.1:7447", 15979, 4318, 82600),
        Socket("[::1]:7447", "[::1]:40000", 77, 0, 12),  # no bytes_sent: nothing sent yet
    ]


def test_lines_without_a_process_are_skipped() -> None:
    text = "0 0 10.0.0.1:1 10.0.0.2:2\n\t bytes_sent:5\n" + CAPTURED
    # The first pair has no users:(...) so it is dropped; pairing of the rest is intact.
    assert [s.pid for s in parse_ss(text)] == [15979, 15982, 15979, 77]
    assert parse_ss("") == []


def test_sockets_are_attributed_to_edges_by_both_ends() -> None:
    socks = parse_ss(CAPTURED)
    pids = {15979: 1, 15982: 2}
    # Agent 1's socket towards agent 2 sent 4551 B; agent 2's towards agent 1 sent 4348 B; the
    # router link (no agent at the far end) belongs to no edge.
    assert per_edge(socks, pids) == {(1, 2): 4551, (2, 1): 4348}
    assert agent_links(socks, pids) == {(1, 2)}
    assert sent_per_process(socks, pids) == {1: 4551 + 4318, 2: 4348}
