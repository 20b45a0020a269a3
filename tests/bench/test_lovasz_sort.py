"""``rwref bench nn``'s Lovász rows: both sorts are timed and checked to agree."""

from rwref.bench.lovasz_sort import bench_lovasz_sort, print_rows


def test_bench_times_both_sorts_and_the_loss(capsys):
    r = bench_lovasz_sort(5000, 6, repeats=1)
    assert set(r) == {"sort_s", "stable_sort_s", "loss_s", "stable_loss_s", "peak_mb"}
    assert all(v > 0 for v in r.values())
    print_rows(quick=True, repeats=1)
    out = capsys.readouterr().out
    assert "lovasz sort N=20000" in out and "ratio=" in out and "lovasz forward" in out
