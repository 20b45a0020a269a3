"""rwref.bench.common: the machine line every benchmark opens with."""

import re

from rwref.bench.common import VECTOR_FLAGS, cpu_description, machine_header


def test_cpu_description_names_model_and_known_vector_flags():
    cpu = cpu_description()
    assert cpu["model"]
    flags = cpu["vector"].split()
    assert flags == ["unknown"] or all(f in VECTOR_FLAGS for f in flags)


def test_machine_header_fields():
    line = machine_header(yardstick=True)
    for field in ("cpu=", "vector=", "cores=", "numba_threads=", "blas=", "matmul_gflops_f32="):
        assert field in line
    rate = float(re.search(r"matmul_gflops_f32=([0-9.]+)", line).group(1))
    assert rate > 0.1
    assert "matmul_gflops_f32" not in machine_header(yardstick=False)
