"""The compile profile's parser (`benchmarks.profile.ir_sizes`) on a hand-made dump."""

from benchmarks.profile import ir_sizes


def test_ir_sizes_counts_lines_of_the_largest_module(tmp_path):
    files = {  # XLA's dump names: module_<id>.<module>.<kernel>_kernel_module.ir-no-opt.ll
        "module_0001.jit_small.add_fusion_kernel_module.ir-no-opt.ll": 3,
        "module_0007.jit_loss.pad_add_fusion.1_kernel_module.ir-no-opt.ll": 5,
        "module_0007.jit_loss.add_divide_fusion_kernel_module.ir-no-opt.ll": 2,
        "module_0007.jit_loss.add_divide_fusion_kernel_module.ir-with-opt.ll": 9,  # not read
    }
    for name, n in files.items():
        (tmp_path / name).write_text("line\n" * n)
    assert ir_sizes(str(tmp_path)) == {"pad_add_fusion.1": 5, "add_divide_fusion": 2}
    assert ir_sizes(str(tmp_path / "missing")) == {}
