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


def _slow_part():
    return sum(i * i for i in range(20000))


def _fast_part():
    return 1


def test_profile_step_counts_calls_per_step_and_ranks_by_own_time():
    from rwref.bench.common import profile_step

    def step():
        _slow_part()
        for _ in range(4):
            _fast_part()
    rows, total = profile_step(step, steps=3, top=50)
    by_name = {name.split(":")[-1]: (calls, sec, share) for name, calls, sec, share in rows}
    assert by_name["_fast_part"][0] == 4 and by_name["_slow_part"][0] == 1
    # the generator inside _slow_part holds its time; _slow_part's own time stays above _fast_part's
    names = [name.split(":")[-1] for name, *_ in rows]
    assert names.index("<genexpr>") < names.index("_fast_part")
    assert total > 0 and 0 < sum(share for *_, share in rows) <= 1.0 + 1e-9
