//! Ground-truth files in numpy's `.npy` format, as VPR datasets publish them:
//!
//! - **VPR-Bench's** `ground_truth_new.npy`: an object array `[Nq, 2]` whose row holds a
//!   query index and the list (or integer array) of its correct reference indices. Object
//!   arrays are Python pickles, read with `serde-pickle` (no Python code is run: unknown
//!   classes are replaced, and only the array's state — shape and items — is read).
//! - an integer matrix `[Nq, K]`: row q lists query q's correct references, padded with
//!   negative values;
//! - a boolean matrix `[Nq, Nr]`: entry (q, r) says whether reference r is correct for query q.
//!
//! Indices are 0-based among each folder's images in loopgan's order (natural order of the
//! file names; the same as Python's `sorted` where the numbers in the names are zero-padded).
//! The rows come out as the CSV's (query, references…) tokens, so both formats share one
//! resolver and one set of checks.

use crate::error::{Error, Result};
use npyz::{DType, NpyFile, TypeChar};
use serde_pickle::Value;
use std::path::Path;

/// One query's row: (query index, its correct reference indices), 0-based listing indices.
pub(super) type Row = (usize, Vec<usize>);

fn bad(path: &Path, msg: impl Into<String>) -> Error {
    Error::File { path: path.display().to_string(), msg: msg.into() }
}

/// The rows of the `.npy` file `path` (`queries`, `references`: the folders' image counts,
/// which a boolean matrix must match).
pub(super) fn rows(path: &Path, queries: usize, references: usize) -> Result<Vec<Row>> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, format!("reading the file: {e}")))?;
    let file = NpyFile::new(&bytes[..]).map_err(|e| {
        bad(
            path,
            format!("not a numpy .npy file ({e}); give a file written by numpy.save, or a CSV `query,references…`"),
        )
    })?;
    let shape = file.shape().to_vec();
    let fortran = file.order() == npyz::Order::Fortran;
    let DType::Plain(t) = file.dtype() else {
        return Err(bad(
            path,
            "a structured array; give an object array [queries, 2], or an integer or boolean matrix",
        ));
    };
    if shape.len() != 2 {
        return Err(bad(
            path,
            format!("an array of shape {shape:?}; give 2 dimensions: [queries, 2] objects, [queries, K] integers or [queries, references] booleans"),
        ));
    }
    let header = file.header().clone();
    let data: &[u8] = file.into_inner();
    let (n, k) = sizes(path, &shape, &t, data.len())?;
    let file = NpyFile::with_header(header, data);
    // element (i, j) of a C- or Fortran-ordered matrix
    let at = |i: usize, j: usize| if fortran { j * n + i } else { i * k + j };
    match t.type_char() {
        TypeChar::Object => {
            // numpy pickles an object array's items in C order whatever its layout
            object_rows(path, file.into_inner(), n, k)
        }
        TypeChar::Int | TypeChar::Uint => {
            let v: Vec<i64> = read_ints(path, file)?;
            // [N, 2] of (query, reference) pairs would read as two references per query
            if k == 2 && n > 1 && (0..n).all(|q| v[at(q, 0)] == q as i64) {
                return Err(bad(
                    path,
                    "an integer matrix [queries, 2] whose first column counts the rows: it may hold (query, \
                     reference) pairs or two references per query; write it as a CSV `query,references…` \
                     or as VPR-Bench's object array",
                ));
            }
            Ok((0..n)
                .map(|q| (q, (0..k).map(|j| v[at(q, j)]).filter(|&r| r >= 0).map(|r| r as usize).collect()))
                .collect())
        }
        TypeChar::Bool => {
            if (n, k) != (queries, references) {
                let hint = if (n, k) == (references, queries) {
                    " (it is [references, queries]: save its transpose, `m.T`)".to_string()
                } else {
                    String::new()
                };
                return Err(bad(
                    path,
                    format!(
                        "a boolean matrix of shape [{n}, {k}], but the folders hold {queries} queries and {references} \
                         references; give it as [queries, references]{hint}"
                    ),
                ));
            }
            let v: Vec<bool> = file.into_vec().map_err(|e| bad(path, format!("reading the matrix: {e}")))?;
            Ok((0..n).map(|q| (q, (0..k).filter(|&j| v[at(q, j)]).collect())).collect())
        }
        other => Err(bad(
            path,
            format!("an array of {other:?} values; give query and reference indices as integers (or a boolean matrix)"),
        )),
    }
}

/// The header's `[queries, K]` as sizes, checked against the `data_len` bytes that follow
/// it before anything is allocated: a matrix's bytes must be exactly what its shape and dtype
/// take (numpy.save writes no more), an object array needs a byte at least per item; a count
/// that overflows is a file error too.
fn sizes(path: &Path, shape: &[u64], t: &npyz::TypeStr, data_len: usize) -> Result<(usize, usize)> {
    let damaged = |need: String| {
        bad(
            path,
            format!(
                "its header gives shape {shape:?} of {t} items, which needs {need}, but {data_len} bytes follow \
                 the header; the file is truncated or its header damaged: save the ground truth again with numpy.save"
            ),
        )
    };
    let (n, k) = match (usize::try_from(shape[0]), usize::try_from(shape[1])) {
        (Ok(n), Ok(k)) => (n, k),
        _ => return Err(damaged("more items than memory can address".into())),
    };
    let object = t.type_char() == TypeChar::Object;
    let item = if object { 1 } else { t.num_bytes().unwrap_or(1) };
    match n.checked_mul(k).and_then(|e| e.checked_mul(item)) {
        Some(need) if need == data_len || (object && need <= data_len) => Ok((n, k)),
        Some(need) if object => Err(damaged(format!("{need} bytes at least"))),
        Some(need) => Err(damaged(format!("{need} bytes"))),
        None => Err(damaged("more bytes than any file holds".into())),
    }
}

fn read_ints(path: &Path, file: NpyFile<&[u8]>) -> Result<Vec<i64>> {
    let err = |e: std::io::Error| bad(path, format!("reading the matrix: {e}"));
    let DType::Plain(t) = file.dtype() else { unreachable!("checked by the caller") };
    match (t.type_char(), t.size_field()) {
        (TypeChar::Int, 8) => file.into_vec::<i64>().map_err(err),
        (TypeChar::Int, 4) => Ok(file.into_vec::<i32>().map_err(err)?.into_iter().map(i64::from).collect()),
        (TypeChar::Int, 2) => Ok(file.into_vec::<i16>().map_err(err)?.into_iter().map(i64::from).collect()),
        (TypeChar::Int, 1) => Ok(file.into_vec::<i8>().map_err(err)?.into_iter().map(i64::from).collect()),
        (TypeChar::Uint, 4) => Ok(file.into_vec::<u32>().map_err(err)?.into_iter().map(i64::from).collect()),
        (TypeChar::Uint, 2) => Ok(file.into_vec::<u16>().map_err(err)?.into_iter().map(i64::from).collect()),
        (TypeChar::Uint, 1) => Ok(file.into_vec::<u8>().map_err(err)?.into_iter().map(i64::from).collect()),
        (TypeChar::Uint, 8) => file
            .into_vec::<u64>()
            .map_err(err)?
            .into_iter()
            .map(|v| i64::try_from(v).map_err(|_| bad(path, format!("index {v} is far out of range"))))
            .collect(),
        (c, s) => Err(bad(path, format!("integers of type {c:?}{s}; give 1-, 2-, 4- or 8-byte integers"))),
    }
}

/// VPR-Bench's object array: the pickle after the header unpickles (classes replaced) to the
/// array's state `(version, shape, dtype, fortran, [items…])`.
fn object_rows(path: &Path, pickle: &[u8], n: usize, k: usize) -> Result<Vec<Row>> {
    if k != 2 {
        return Err(bad(
            path,
            format!("an object array of shape [{n}, {k}]; VPR-Bench's ground truth is [queries, 2]: a query index and the list of its correct references"),
        ));
    }
    let opts = serde_pickle::DeOptions::new().replace_unresolved_globals().keep_restore_state().decode_strings();
    let unreadable =
        |e: String| bad(path, format!("the object array's pickle does not read ({e}); save it with numpy.save"));
    let pickle = super::pickle::with_built_objects(pickle).map_err(unreadable)?;
    let value = serde_pickle::value_from_slice(&pickle, opts).map_err(|e| unreadable(e.to_string()))?;
    let items = match state(&value) {
        Value::Tuple(state) if state.len() == 5 => match &state[4] {
            Value::List(items) => items,
            _ => return Err(bad(path, "the object array holds no list of items; save it with numpy.save")),
        },
        _ => return Err(bad(path, "the pickle is not a numpy array; save the ground truth with numpy.save")),
    };
    if items.len() != n * 2 {
        return Err(bad(
            path,
            format!("{} items in the object array of shape [{n}, 2]; the file is damaged", items.len()),
        ));
    }
    let item = |q: usize, j: usize| &items[q * 2 + j];
    (0..n)
        .map(|row| {
            let ctx = |what: &str| format!("row {row}: {what}");
            let q = match integers(item(row, 0)) {
                Some(v) if v.len() == 1 => v[0],
                _ => return Err(bad(path, ctx("the query index is no integer"))),
            };
            let refs = integers(item(row, 1)).ok_or_else(|| {
                bad(
                    path,
                    ctx("the correct references are no list of little-endian integers; save them as Python ints \
                         or an int64 array with numpy.save under Python 3"),
                )
            })?;
            let index = |v: i64, role: &str| {
                usize::try_from(v).map_err(|_| {
                    let hint = if role == "reference" { " (-1 marks a query with no correct reference)" } else { "" };
                    bad(path, ctx(&format!("{role} index {v} is negative; give 0-based indices{hint}")))
                })
            };
            // -1 is VPR-Bench's "no correct reference", as negatives pad an integer matrix
            let refs = refs.into_iter().filter(|&r| r != -1).map(|r| index(r, "reference"));
            Ok((index(q, "query")?, refs.collect::<Result<_>>()?))
        })
        .collect()
}

/// A built object's state (`(arguments, state, BUILT)` from [`super::pickle`]); any other
/// value as it is.
fn state(v: &Value) -> &Value {
    match built(v) {
        Some((_, state)) => state,
        None => v,
    }
}

/// A built object's (constructor arguments, state), as [`super::pickle`] leaves them.
fn built(v: &Value) -> Option<(&Value, &Value)> {
    match v {
        Value::Tuple(xs) => match xs.as_slice() {
            [args, state, Value::String(m)] if m == super::pickle::BUILT => Some((args, state)),
            _ => None,
        },
        _ => None,
    }
}

/// The integers an item holds: a Python int, a list or tuple of them, a numpy integer scalar
/// (`(dtype, bytes)`) or a 1-D numpy integer array (`(version, shape, dtype, fortran, bytes)`);
/// numpy's bytes are little-endian integers of the size the byte count gives.
fn integers(v: &Value) -> Option<Vec<i64>> {
    match state(v) {
        Value::I64(i) => Some(vec![*i]),
        Value::Int(big) => i64::try_from(big.clone()).ok().map(|i| vec![i]),
        Value::List(xs) | Value::Tuple(xs) if xs.iter().all(|x| matches!(x, Value::I64(_) | Value::Int(_))) => {
            xs.iter().map(|x| integers(x).map(|v| v[0])).collect()
        }
        Value::Tuple(xs) => match xs.as_slice() {
            [dtype, Value::Bytes(b)] => ints(dtype, b, 1).filter(|v| v.len() == 1),
            [_, Value::Tuple(shape), dtype, _, Value::Bytes(b)] => {
                let len = match shape.as_slice() {
                    [] => 1,
                    [Value::I64(l)] => usize::try_from(*l).ok()?,
                    _ => return None,
                };
                ints(dtype, b, len)
            }
            _ => None,
        },
        _ => None,
    }
}

/// `b` as `len` integers of the numpy dtype `dtype` (as unpickled and built: its
/// constructor's arguments `("i8", …)`, which give the kind, and its state `(3, "<", …)`, which
/// gives the byte order): little-endian or single-byte integers, signed unless the dtype says
/// `u`; a float, big-endian or other dtype gives `None`. A dtype whose kind is not spelt out
/// is read as signed integers.
fn ints(dtype: &Value, b: &[u8], len: usize) -> Option<Vec<i64>> {
    let strings_of = |v: &'_ Value| -> Vec<String> {
        match v {
            Value::Tuple(xs) | Value::List(xs) => {
                xs.iter().filter_map(|x| if let Value::String(s) = x { Some(s.clone()) } else { None }).collect()
            }
            _ => Vec::new(),
        }
    };
    let strings: Vec<String> = match built(dtype) {
        Some((args, state)) => [strings_of(args), strings_of(state)].concat(),
        None => strings_of(dtype),
    };
    if strings.iter().any(|s| s.starts_with('>')) {
        return None; // big-endian
    }
    let kind = strings
        .iter()
        .find_map(|s| s.trim_start_matches(['<', '=', '|', '>']).chars().next().filter(char::is_ascii_alphabetic));
    match kind {
        Some('i') | None => le_ints(b, len, true),
        Some('u') => le_ints(b, len, false),
        Some(_) => None, // floats, booleans, strings: not indices
    }
}

/// `b` as `len` little-endian integers of `b.len() / len` bytes each (1, 2, 4 or 8), signed or not.
fn le_ints(b: &[u8], len: usize, signed: bool) -> Option<Vec<i64>> {
    if len == 0 {
        return b.is_empty().then(Vec::new);
    }
    let size = b.len() / len;
    if size * len != b.len() || ![1, 2, 4, 8].contains(&size) {
        return None;
    }
    Some(
        b.chunks_exact(size)
            .map(|c| {
                let mut w = [if signed && c[size - 1] & 0x80 != 0 { 0xff } else { 0 }; 8];
                w[..size].copy_from_slice(c);
                i64::from_le_bytes(w)
            })
            .collect(),
    )
}
