"""Writes the numpy ground-truth fixtures of kernels_tests/ground_truth.rs.

The test's VPR layout: ref/ holds frames 1..40 of a synthetic route, query/ frames
5, 7, ..., 35; query i (frame k = 5 + 2i) is correct at frames k-1, k, k+1, which are
reference indices k-2, k-1, k. Each file encodes those sets the way a published dataset
does: VPR-Bench's object array (Python ints; numpy ints and arrays; pickle protocol 2 as
Python 2's numpy wrote it; rows sharing one array, as numpy 2 pickles them; -1 for "no
correct reference"), an index matrix padded with -1, and a boolean matrix. The rest are
files to refuse (a duplicated row, negative indices, float or big-endian items, an empty
object array for the fuzz test to give absurd shapes).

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

# -1 marks "no correct reference" (VPR-Bench's marker); other negative values are errors
bad = vpr_bench(False)
bad[3][1] = [2, -2]
save("negative_index.npy", bad)

# item arrays that are not little-endian integers: refused, not misread
for name, dtype in [("big_endian_items.npy", ">i8"), ("float_items.npy", np.float64)]:
    gt = vpr_bench(False)
    for i, k in enumerate(QUERIES):
        gt[i][1] = np.array(refs_of(k), dtype=dtype)
    save(name, gt)

# rows sharing one array (the pickle memoises it: the second row refers to the first's
# object): queries 4m..4m+3 share the array [4m, 4m + 1]
gt = np.empty([len(QUERIES), 2], dtype=object)
shared = [np.array([4 * m, 4 * m + 1], dtype=np.int64) for m in range(len(QUERIES) // 4)]
for i in range(len(QUERIES)):
    gt[i][0] = np.int64(i)
    gt[i][1] = shared[i // 4]
save("vpr_bench_shared_rows.npy", gt)

# row 5 is a copy of row 3 (the same objects, memoised): query 3 listed twice
gt = vpr_bench(True)
gt[5] = gt[3]
save("vpr_bench_duplicate_row.npy", gt)

# queries 2, 4 and 6 have no correct reference, marked -1 as a Python int, a list and an array
gt = vpr_bench(False)
gt[2][1] = -1
gt[4][1] = [-1]
gt[6][1] = np.array([-1], dtype=np.int64)
save("vpr_bench_no_match.npy", gt)

# an object array with no rows: the fuzz test gives it absurd shapes (a row count whose
# double wraps to 0 must not meet its empty item list)
save("empty_objects.npy", np.empty([0, 2], dtype=object))
