"""The one-screen summary a command prints after a run."""

from __future__ import annotations

from ..estimation.health import nis_advice
from ..estimation.types import RunResult
from ..evaluation.consistency import nis_statistics
from ..io.checks import FAULT_LABELS
from ..io.reader import SensorCounts
from ..yamlio import cut

LIVE_LABELS = {"packets": "datagrams received", "malformed": "malformed (dropped)",
               "lost": "lost (sequence numbers that never arrived intact)", "duplicate": "duplicated (dropped)",
               "reordered": "arrived after a later packet", "backlog_overflow": "not tracked (backlog full)",
               "not_allowed": "from senders outside --allow (dropped)",
               "unauthenticated": "unauthenticated (dropped: the wrong packet version for --key)",
               "forged": "forged (dropped: HMAC tag wrong)", "replayed": "replayed (dropped: sequence number seen)",
               "implausible_stamp": "stamped implausibly against the session's clock (dropped)",
               "clock_jumps": "jumps of the sender's clock followed",
               "viewer_failed": "viewer failed", "journal_cut": "journal ends in a cut record",
               "journal_damaged": "damaged places in the journal (resynchronised)",
               "journal_skipped_records": "journal records skipped", "journal_skipped_bytes": "journal bytes skipped",
               "older": "older than the latest (left out, as the live EKF refused them)"}
"""Labels of the live counts (``datasets/README.md`` section 7)."""


def summary_text(res: RunResult, rec: SensorCounts, extra: list[str] | None = None) -> str:
    """Estimates, messages, rate, the estimator's info, NIS against its band, reading counts."""
    st = nis_statistics(res.nis_tally if res.nis_tally is not None else res.nis)
    c = res.counts
    n_msgs = rec.n_messages
    lines = [f"{res.method}: {res.estimate_count} estimates from {n_msgs} messages "
             f"({rec.n_strings} strings) in {res.elapsed_s:.2f} s "
             f"({n_msgs / max(res.elapsed_s, 1e-9):.0f} messages/s)",
             f"  state size {len(res.state_names)}"]
    for k, v in res.info.items():
        lines.append(f"  {k}: {v}")
    if st.get("count") and res.method.startswith("ekf"):
        ok = st["band_lo"] <= st["mean_per_dof"] <= st["band_hi"]
        lines.append(f"  NIS per dof {st['mean_per_dof']:.3f} (95% band {st['band_lo']:.3f}..{st['band_hi']:.3f}"
                     f"{', inside' if ok else ', OUTSIDE'}); {100 * st['fraction_above_97.5']:.1f}% of "
                     f"{st['count']} above their 97.5% quantile")
        advice = nis_advice(st["mean_per_dof"], st["band_lo"], st["band_hi"])
        if advice:
            lines.append(f"  NIS OUTSIDE its band means {advice}")
    if c:
        shown = dict(c)
        if "unknown" in shown and rec.unknown_names:  # the reader dropped them before the estimator
            shown["unknown"] = sum(rec.unknown_names.values())
        lines.append("  readings: " + ", ".join(f"{k} {v}" for k, v in shown.items()))
    lines += fault_lines(rec.faults)
    if rec.unknown_names:
        unknown = sorted(rec.unknown_names.items())
        shown_names = ", ".join(f"{cut(k, 60)} ({v})" for k, v in unknown[:20])
        more = f", and {len(unknown) - 20} more" if len(unknown) > 20 else ""
        lines.append(f"  ignored unknown names: {shown_names}{more}")
    lines += extra or []
    return "\n".join(lines)


def isolation_warnings(res: RunResult) -> list[str]:
    """The warning line of a run whose estimator isolated sensors as faulty (by name, with the
    reason and the period; :mod:`~iscr_fusion.estimation.faults`): printed on stderr, ``--quiet`` too."""
    text = res.info.get("isolated sensors")
    return [f"warning: sensors isolated as faulty and left out of the estimate: {text}"] if text else []


def fault_lines(faults: dict[str, int]) -> list[str]:
    """One line per data fault counted while reading (the stamp policy, dropped readings) and,
    for a live session, per packet count."""
    live = [f"{faults[k]} {label}" for k, label in LIVE_LABELS.items() if faults.get(k)]
    data = [f"{faults[k]} {label}" for k, label in FAULT_LABELS.items() if faults.get(k) and k != "unknown"]
    out = ["  packets: " + ", ".join(live)] if live else []
    return out + sender_lines(faults) + [f"  data faults: {d}" for d in data]


def sender_lines(faults: dict[str, int]) -> list[str]:
    """One line per sender of a live session that had packets dropped (the ``sender <addr> <verdict>``
    counts of :class:`~iscr_fusion.io.udp.PacketDecoder`), with what was accepted from it."""
    per: dict[str, dict[str, int]] = {}
    for k, v in faults.items():
        if k.startswith("sender ") and v:
            who, _, verdict = k[len("sender "):].rpartition(" ")
            per.setdefault(who, {})[verdict] = v
    def first_accepted(kv: tuple[str, int]) -> bool:
        return kv[0] != "accepted"
    return [f"  sender {who}: " + ", ".join(f"{v} {k}" for k, v in sorted(c.items(), key=first_accepted))
            for who, c in per.items() if set(c) != {"accepted"}]
