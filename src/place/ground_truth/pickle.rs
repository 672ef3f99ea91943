//! Makes a numpy pickle's shared objects readable by `serde-pickle`.
//!
//! A pickle builds a numpy array or dtype in two steps: `REDUCE` makes a stand-in from the
//! constructor's arguments, which is memoised, and `BUILD` then sets its state (shape, dtype,
//! bytes). Python mutates the memoised object, so a later reference (`BINGET`) to it — a row
//! sharing another row's array, a duplicated row, every use of a dtype after its first — sees
//! the built object. `serde-pickle` has immutable values: its `BUILD` replaces the stand-in on
//! the stack but not in the memo, so those references read the constructor's arguments and
//! the array's data is lost.
//!
//! [`with_built_objects`] rewrites the opcode stream so that nothing depends on that: each
//! `BUILD` becomes a tuple `(arguments, state, `[`BUILT`]`)` (the arguments carry a dtype's
//! kind, `i8`, the state its byte order), and each reference to a built object becomes a
//! replay of the opcodes that built it (without their memo writes, so the memo stays as the
//! file wrote it). The stream is walked with a model of the pickle stack that tracks only
//! where each item began and under which memo id it was stored; nothing is executed.

use std::collections::{HashMap, HashSet};

/// The third item of the tuple a rewritten `BUILD` leaves: `(arguments, state, BUILT)`.
pub(super) const BUILT: &str = "\u{0}loopgan:built";

/// An item of the modelled stack: a mark, or an object with the first output opcode that
/// went into it and the memo id it was last stored under.
#[derive(Clone, Copy)]
struct Slot {
    mark: bool,
    id: Option<u32>,
    first: usize,
}

/// What an opcode does to the stack (as far as the rewrite needs to know).
enum Effect {
    /// Pops `pop` objects and pushes one.
    Push {
        pop: usize,
    },
    /// Pops `pop` objects, modifying the one below (`APPEND`, `SETITEM`).
    Modify {
        pop: usize,
    },
    /// Pops back to the last mark, pushing one object if `push`.
    ToMark {
        push: bool,
    },
    Mark,
    Pop,
    Dup,
    Put(u32),
    Memoize,
    Get(u32),
    Build,
    /// No stack effect (`PROTO`).
    Nothing,
    /// Framing, dropped (frames are hints; the rewrite changes their lengths).
    Frame,
    Stop,
}

/// How an opcode's argument is laid out after it.
enum Arg {
    None,
    Fixed(usize),
    Line,
    TwoLines,
    /// Data whose length precedes it in 1, 4 or 8 little-endian bytes.
    Counted(usize),
}

fn opcode(code: u8) -> Option<(Arg, Effect)> {
    use Arg::*;
    use Effect::*;
    let push = Push { pop: 0 };
    Some(match code {
        b'(' => (None, Mark),
        b'.' => (None, Stop),
        b'0' => (None, Pop),
        b'1' => (None, ToMark { push: false }),
        b'2' => (None, Dup),
        b'F' | b'I' | b'L' | b'P' | b'S' | b'V' => (Line, push),
        b'J' => (Fixed(4), push),
        b'K' => (Fixed(1), push),
        b'M' => (Fixed(2), push),
        b'G' => (Fixed(8), push),
        b'N' | b'}' | b']' | b')' | 0x88 | 0x89 | 0x8f | 0x97 => (None, push),
        b'Q' | 0x85 | 0x98 => (None, Push { pop: 1 }),
        b'R' | 0x81 | 0x86 | 0x93 => (None, Push { pop: 2 }),
        0x87 | 0x92 => (None, Push { pop: 3 }),
        b'T' | b'X' | b'B' | 0x8b => (Counted(4), push),
        b'U' | b'C' | 0x8a | 0x8c => (Counted(1), push),
        0x8d | 0x8e | 0x96 => (Counted(8), push),
        b'a' => (None, Modify { pop: 1 }),
        b's' => (None, Modify { pop: 2 }),
        b'b' => (None, Build),
        b'c' => (TwoLines, push),
        b'i' => (TwoLines, ToMark { push: true }),
        b'd' | b'l' | b'o' | b't' | 0x91 => (None, ToMark { push: true }),
        b'e' | b'u' | 0x90 => (None, ToMark { push: false }),
        b'g' | b'p' => (Line, Nothing), // id parsed below
        b'h' | b'q' => (Fixed(1), Nothing),
        b'j' | b'r' => (Fixed(4), Nothing),
        0x82 => (Fixed(1), push),
        0x83 => (Fixed(2), push),
        0x84 => (Fixed(4), push),
        0x80 => (Fixed(1), Nothing),
        0x94 => (None, Memoize),
        0x95 => (Fixed(8), Frame),
        _ => return Option::None,
    })
}

/// The memo id of a `GET`/`PUT` family opcode from its argument bytes.
fn memo_id(code: u8, arg: &[u8]) -> Option<u32> {
    match code {
        b'g' | b'p' => std::str::from_utf8(arg).ok()?.trim().parse().ok(),
        b'h' | b'q' => arg.first().map(|&b| u32::from(b)),
        _ => arg.try_into().ok().map(u32::from_le_bytes),
    }
}

/// `pickle` rewritten as the module doc says; an error says why the stream cannot be walked
/// (truncated, an unknown opcode, a stack that does not hold what an opcode takes, or replays
/// that would grow it past 16 times its size plus 1 MiB).
pub(super) fn with_built_objects(pickle: &[u8]) -> Result<Vec<u8>, String> {
    let limit = pickle.len().saturating_mul(16).saturating_add(1 << 20);
    let mut out: Vec<u8> = Vec::with_capacity(pickle.len());
    // each output opcode: its bytes in `out` and whether it writes the memo
    let mut ops: Vec<(usize, usize, bool)> = Vec::new();
    let mut stack: Vec<Slot> = Vec::new();
    let mut defined: HashSet<u32> = HashSet::new();
    // memo id → the output opcodes (first, last inclusive) that built the object stored there
    let mut built: HashMap<u32, (usize, usize)> = HashMap::new();
    let mut pos = 0usize;
    let short = || "the pickle ends inside an opcode".to_string();
    let underflow = |code: u8| format!("opcode 0x{code:02x} finds the pickle's stack without what it takes");
    loop {
        let start = pos;
        let code = *pickle.get(pos).ok_or_else(|| "the pickle ends before its STOP opcode".to_string())?;
        pos += 1;
        let (arg, effect) = opcode(code).ok_or_else(|| format!("unknown pickle opcode 0x{code:02x}"))?;
        let arg_start = pos;
        let line_end = |from: usize| -> Result<usize, String> {
            let rest = pickle.get(from..).ok_or_else(short)?;
            rest.iter().position(|&b| b == b'\n').map(|i| from + i + 1).ok_or_else(short)
        };
        pos = match arg {
            Arg::None => pos,
            Arg::Fixed(n) => pos.checked_add(n).filter(|&e| e <= pickle.len()).ok_or_else(short)?,
            Arg::Line => line_end(pos)?,
            Arg::TwoLines => line_end(line_end(pos)?)?,
            Arg::Counted(n) => {
                let len_end = pos.checked_add(n).filter(|&e| e <= pickle.len()).ok_or_else(short)?;
                let mut len = [0u8; 8];
                len[..n].copy_from_slice(&pickle[pos..len_end]);
                let len = usize::try_from(u64::from_le_bytes(len)).map_err(|_| short())?;
                len_end.checked_add(len).filter(|&e| e <= pickle.len()).ok_or_else(short)?
            }
        };
        let bytes = &pickle[start..pos];
        let effect = match (code, effect) {
            (b'g' | b'h' | b'j', _) => {
                Effect::Get(memo_id(code, &pickle[arg_start..pos]).ok_or_else(|| "a bad memo id".to_string())?)
            }
            (b'p' | b'q' | b'r', _) => {
                Effect::Put(memo_id(code, &pickle[arg_start..pos]).ok_or_else(|| "a bad memo id".to_string())?)
            }
            (_, e) => e,
        };
        let emit = |out: &mut Vec<u8>, ops: &mut Vec<(usize, usize, bool)>, b: &[u8], put: bool| {
            ops.push((out.len(), out.len() + b.len(), put));
            out.extend_from_slice(b);
            ops.len() - 1
        };
        let pop_object = |stack: &mut Vec<Slot>| stack.pop().filter(|s| !s.mark).ok_or_else(|| underflow(code));
        match effect {
            Effect::Frame => {}
            Effect::Stop => {
                emit(&mut out, &mut ops, bytes, false);
                // whatever follows is left for the reader to judge, as in the original
                out.extend_from_slice(&pickle[pos..]);
                return Ok(out);
            }
            Effect::Nothing => {
                emit(&mut out, &mut ops, bytes, false);
            }
            Effect::Mark => {
                let first = emit(&mut out, &mut ops, bytes, false);
                stack.push(Slot { mark: true, id: None, first });
            }
            Effect::Push { pop } => {
                let at = emit(&mut out, &mut ops, bytes, false);
                let mut first = at;
                for _ in 0..pop {
                    first = pop_object(&mut stack)?.first;
                }
                stack.push(Slot { mark: false, id: None, first });
            }
            Effect::Modify { pop } => {
                emit(&mut out, &mut ops, bytes, false);
                for _ in 0..pop {
                    pop_object(&mut stack)?;
                }
                if stack.last().is_none_or(|s| s.mark) {
                    return Err(underflow(code));
                }
            }
            Effect::ToMark { push } => {
                emit(&mut out, &mut ops, bytes, false);
                let mark = loop {
                    match stack.pop() {
                        Some(s) if s.mark => break s,
                        Some(_) => {}
                        None => return Err(underflow(code)),
                    }
                };
                if push {
                    stack.push(Slot { mark: false, id: None, first: mark.first });
                }
            }
            Effect::Pop => {
                emit(&mut out, &mut ops, bytes, false);
                stack.pop().ok_or_else(|| underflow(code))?;
            }
            Effect::Dup => {
                emit(&mut out, &mut ops, bytes, false);
                let top = *stack.last().filter(|s| !s.mark).ok_or_else(|| underflow(code))?;
                stack.push(top);
            }
            Effect::Put(_) | Effect::Memoize => {
                let id = match effect {
                    Effect::Put(id) => id,
                    // Python's MEMOIZE stores under the memo's size, as serde-pickle does
                    _ => u32::try_from(defined.len()).map_err(|_| "too many memo entries".to_string())?,
                };
                emit(&mut out, &mut ops, bytes, true);
                defined.insert(id);
                stack.last_mut().filter(|s| !s.mark).ok_or_else(|| underflow(code))?.id = Some(id);
            }
            Effect::Get(id) => match built.get(&id).copied() {
                Some((first, last)) => {
                    let replay_first = ops.len();
                    for k in first..=last {
                        let (a, b, put) = ops[k];
                        if !put {
                            let piece = out[a..b].to_vec();
                            emit(&mut out, &mut ops, &piece, false);
                        }
                    }
                    stack.push(Slot { mark: false, id: None, first: replay_first });
                }
                None => {
                    let first = emit(&mut out, &mut ops, bytes, false);
                    stack.push(Slot { mark: false, id: Some(id), first });
                }
            },
            Effect::Build => {
                pop_object(&mut stack)?; // the state
                let obj = *stack.last().filter(|s| !s.mark).ok_or_else(|| underflow(code))?;
                let mut marker = vec![0x8c, BUILT.len() as u8];
                marker.extend_from_slice(BUILT.as_bytes());
                emit(&mut out, &mut ops, &marker, false);
                let last = emit(&mut out, &mut ops, &[0x87], false); // TUPLE3
                if let Some(id) = obj.id {
                    built.insert(id, (obj.first, last));
                }
            }
        }
        if out.len() > limit {
            return Err(format!(
                "its shared objects would expand the pickle past {limit} bytes; save the ground truth without \
                 shared items (or as a CSV)"
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_damaged_stream_is_an_error_not_a_panic() {
        // truncated argument, unknown opcode, empty stack, no STOP
        for bad in [&b"\x80"[..], b"\xff.", b"b.", b"K\x01", b"\x8c\x05ab", b"0."] {
            assert!(with_built_objects(bad).is_err(), "{bad:?}");
        }
        assert_eq!(with_built_objects(b"K\x01.").unwrap(), b"K\x01.");
    }
}
