"""``endoservo.report``: what report.md says about the latency the trials used."""

from endoservo.report import write_report

RESULTS = {"version": "0", "preset": "quick", "profile": "paper", "wall_time_s": 60.0,
           "latency_ms": {"p50": 5.0, "p99": 9.0}}  # fmt: skip


def test_report_names_a_fixed_delivery_latency_only_when_one_was_used(tmp_path):
    measured = write_report(RESULTS, tmp_path).read_text()
    assert "p50 5.00 ms, p99 9.00 ms" in measured and "a fixed" not in measured
    fixed = " ".join(write_report(RESULTS, tmp_path, delivery_latency_s=0.025).read_text().split())
    assert "delivered each estimate a fixed 25 ms after its frame" in fixed


def test_report_names_the_weights_and_kernels_a_second_machine_must_match(tmp_path):
    digests = {"theta1": "a" * 64, "theta2_1": "b" * 64, "features": "c" * 64}
    numerics = {"cpu": "Some CPU", "torch": "2.13.0+cpu", "torch_cpu_capability": "AVX2",
                "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
                "MKL_CBWR": None}  # fmt: skip
    text = write_report({**RESULTS, "model_sha256": digests, "numerics": numerics}, tmp_path)
    text = text.read_text()
    assert "## Reproducibility" in text
    assert "| theta1 | `aaaaaaaaaaaa` |" in text and "| features | `cccccccccccc` |" in text
    assert "torch 2.13.0+cpu with AVX2 kernels" in text and "`MKL_CBWR=None`" in text
    assert "Reproducibility" not in write_report(RESULTS, tmp_path).read_text()
