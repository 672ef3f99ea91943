"""Writes the numpy ground-truth fixtures of kernels_tests/ground_truth.rs.

The test's VPR layout: ref/ holds frames 1..40 of a synthetic route, query/ frames
5, 7, ..., 35; query i (frame k = 5 + 2i) is correct at frames k-1, k, k+1, which are
reference indices k-2, k-1, k. Each file encodes those sets the way a published dataset
does: VPR-Bench's object array (Python ints; numpy ints and arrays; pickle protocol 2 as
Python 2's numpy wrote it), an index matrix padded with -1, and a boolean matrix.

    python3 -m venv /tmp/np && /tmp/np/bin/pip install numpy
    /tmp/np/bin/python data/ground_truth/make_ground_truth.py
"""
import os
import pickle

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
QUERIES = [5 + 2 * i for i in range(16)]
REFS = 40


def refs_of(k):
    return [k - 2, k - 1, k]


def save(name, array):
    np.save(os.path.join(HERE, name), array)


def vpr_bench(numpy_items):
    gt = np.empty([len(QUERIES), 2], dtype=object)
    for i, k in enumerate(QUERIES):
        gt[i][0] = np.int64(i) if numpy_items else i
        gt[i][1] = np.array(refs_of(k), dtype=np.int64) if numpy_items else refs_of(k)
    return gt


save("vpr_bench.npy", vpr_bench(False))
save("vpr_bench_numpy_items.npy", vpr_bench(True))
with open(os.path.join(HERE, "vpr_bench_protocol2.npy"), "wb") as f:
    gt = vpr_bench(False)
    np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(gt))
    pickle.dump(gt, f, protocol=2)

index = np.full([len(QUERIES), 4], -1, dtype=np.int32)
for i, k in enumerate(QUERIES):
    index[i, :3] = refs_of(k)
save("index_matrix.npy", index)

mask = np.zeros([len(QUERIES), REFS], dtype=bool)
for i, k in enumerate(QUERIES):
    mask[i, refs_of(k)] = True
save("bool_matrix.npy", mask)
save("bool_matrix_transposed.npy", mask.T.copy())
save("bool_matrix_fortran.npy", np.asfortranarray(mask))

pairs = np.stack([np.arange(len(QUERIES)), [k - 1 for k in QUERIES]], axis=1)
save("pairs.npy", pairs)

bad = vpr_bench(False)
bad[3][1] = [2, -1]
save("negative_index.npy", bad)

# item arrays that are not little-endian integers: refused, not misread
for name, dtype in [("big_endian_items.npy", ">i8"), ("float_items.npy", np.float64)]:
    gt = vpr_bench(False)
    for i, k in enumerate(QUERIES):
        gt[i][1] = np.array(refs_of(k), dtype=dtype)
    save(name, gt)
