"""``endoservo.report``: what report.md says about the latency the trials used."""

from endoservo.report import write_report

RESULTS = {"version": "0", "preset": "quick", "profile": "paper", "wall_time_s": 60.0,
           "latency_ms": {"p50": 5.0, "p99": 9.0}}  # fmt: skip


def test_report_names_a_fixed_delivery_latency_only_when_one_was_used(tmp_path):
    measured = write_report(RESULTS, tmp_path).read_text()
    assert "p50 5.00 ms, p99 9.00 ms" in measured and "a fixed" not in measured
    fixed = " ".join(write_report(RESULTS, tmp_path, delivery_latency_s=0.025).read_text().split())
    assert "delivered each estimate a fixed 25 ms after its frame" in fixed
