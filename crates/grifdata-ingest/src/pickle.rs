//! A pickle reader for protocols 2 to 5 that understands numpy arrays and nothing that
//! could execute: the only globals it resolves are numpy's array and dtype reconstruction
//! (`numpy.core.multiarray._reconstruct`, `numpy._core.multiarray._reconstruct`,
//! `numpy.ndarray`, `numpy.dtype`, `numpy.core.multiarray.scalar`, numpy 2's protocol-5
//! `numpy._core.numeric._frombuffer` with the in-band buffer opcodes) and `_codecs.encode`
//! (how protocol 2 spells bytes). Any other global is an error naming it.

use std::collections::HashMap;

/// What can go wrong reading a pickle.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PickleError {
    /// The data ends before STOP.
    #[error(
        "pickle is truncated at byte {offset} (the file was cut short; re-copy it from the robot)"
    )]
    Truncated {
        /// Where the data ran out.
        offset: usize,
    },
    /// An opcode this reader does not implement.
    #[error(
        "unsupported pickle opcode 0x{opcode:02x} at byte {offset}; only protocols 2-5 with numpy arrays are read"
    )]
    UnknownOpcode {
        /// The opcode byte.
        opcode: u8,
        /// Its position.
        offset: usize,
    },
    /// A global outside the numpy allow-list.
    #[error(
        "pickle refers to {module}.{name}, which grifdata refuses: only numpy arrays, numbers, strings, lists, tuples and dicts are read (a pickle global could run code)"
    )]
    ForbiddenGlobal {
        /// Module name.
        module: String,
        /// Attribute name.
        name: String,
    },
    /// A structure that does not make sense.
    #[error("malformed pickle at byte {offset}: {message}")]
    Malformed {
        /// Position.
        offset: usize,
        /// What is wrong.
        message: String,
    },
}

type Result<T> = std::result::Result<T, PickleError>;

/// A numpy element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dtype {
    /// `f` float, `i` signed, `u` unsigned, `b` bool.
    pub kind: char,
    /// Bytes per element.
    pub size: usize,
    /// Byte order of the raw data.
    pub little_endian: bool,
}

impl Dtype {
    fn parse(spec: &str) -> Option<Self> {
        let (order, rest) = match spec.as_bytes().first()? {
            b'<' | b'|' | b'=' => (true, &spec[1..]),
            b'>' => (false, &spec[1..]),
            _ => (true, spec),
        };
        let kind = rest.chars().next()?;
        let size: usize = rest[1..].parse().ok()?;
        matches!(
            (kind, size),
            ('f', 4 | 8) | ('i' | 'u', 1 | 2 | 4 | 8) | ('b', 1)
        )
        .then_some(Self {
            kind,
            size,
            little_endian: order,
        })
    }

    fn read(self, bytes: &[u8]) -> f64 {
        let mut buffer = [0_u8; 8];
        buffer[..self.size].copy_from_slice(bytes);
        if !self.little_endian {
            buffer[..self.size].reverse();
        }
        match (self.kind, self.size) {
            ('f', 4) => f64::from(f32::from_le_bytes([
                buffer[0], buffer[1], buffer[2], buffer[3],
            ])),
            ('f', _) => f64::from_le_bytes(buffer),
            ('i', n) => {
                let shift = 64 - 8 * n as u32;
                ((i64::from_le_bytes(buffer) << shift) >> shift) as f64
            }
            _ => u64::from_le_bytes(buffer) as f64,
        }
    }
}

/// A rebuilt numpy array.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// Element type.
    pub dtype: Dtype,
    /// Shape.
    pub shape: Vec<usize>,
    /// True when `data` is in Fortran (column-major) order.
    pub fortran_order: bool,
    /// Raw element bytes.
    pub data: Vec<u8>,
}

impl NdArray {
    /// Number of elements.
    #[must_use]
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when the array has no elements.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements as f64 in C (row-major) order.
    #[must_use]
    pub fn to_f64(&self) -> Vec<f64> {
        let n = self.len();
        let size = self.dtype.size;
        let at = |i: usize| self.dtype.read(&self.data[i * size..(i + 1) * size]);
        if !self.fortran_order || self.shape.len() < 2 {
            return (0..n).map(at).collect();
        }
        // Map each C-order index to its Fortran-order position.
        let mut out = Vec::with_capacity(n);
        let mut index = vec![0; self.shape.len()];
        for _ in 0..n {
            let mut position = 0;
            let mut stride = 1;
            for (axis, &i) in index.iter().enumerate() {
                position += i * stride;
                stride *= self.shape[axis];
            }
            out.push(at(position));
            for axis in (0..self.shape.len()).rev() {
                index[axis] += 1;
                if index[axis] < self.shape[axis] {
                    break;
                }
                index[axis] = 0;
            }
        }
        out
    }
}

/// A decoded pickle value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// A bool.
    Bool(bool),
    /// An int that fits in i64.
    Int(i64),
    /// A float (numpy float scalars too).
    Float(f64),
    /// A str.
    Str(String),
    /// bytes or bytearray.
    Bytes(Vec<u8>),
    /// A list.
    List(Vec<Value>),
    /// A tuple.
    Tuple(Vec<Value>),
    /// A dict, entries in insertion order.
    Dict(Vec<(Value, Value)>),
    /// A numpy array.
    Array(NdArray),
    /// A numpy dtype.
    Dtype(Dtype),
    /// An allowed global, before it is called.
    Global(AllowedGlobal),
    /// An array allocated by `_reconstruct` whose state is still to come.
    PendingArray,
}

/// The globals the reader resolves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AllowedGlobal {
    /// `numpy.core.multiarray._reconstruct`.
    Reconstruct,
    /// `numpy.ndarray`.
    NdArrayClass,
    /// `numpy.dtype`.
    DtypeClass,
    /// `numpy.core.multiarray.scalar`.
    Scalar,
    /// `_codecs.encode`.
    Encode,
    /// `builtins.bytes` (protocol 2 writes empty bytes as `bytes()`).
    EmptyBytes,
    /// `numpy._core.numeric._frombuffer` (numpy 2 with protocol 5: an array rebuilt from a
    /// buffer, a dtype, a shape and an order).
    FromBuffer,
}

impl Value {
    /// Looks up a string key of a dict.
    #[must_use]
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Self::Dict(entries) => entries
                .iter()
                .find(|(k, _)| matches!(k, Self::Str(s) if s == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }

    /// The array, if this is one.
    #[must_use]
    pub fn as_array(&self) -> Option<&NdArray> {
        match self {
            Self::Array(a) => Some(a),
            _ => None,
        }
    }

    /// The string, if this is one.
    #[must_use]
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Self::Str(s) => Some(s),
            _ => None,
        }
    }

    /// Numbers as f64: an array, a list or tuple of numbers, or a single number.
    #[must_use]
    pub fn to_f64_vec(&self) -> Option<Vec<f64>> {
        match self {
            Self::Array(a) => Some(a.to_f64()),
            Self::List(items) | Self::Tuple(items) => items.iter().map(Self::as_f64).collect(),
            other => other.as_f64().map(|v| vec![v]),
        }
    }

    /// A number as f64.
    #[must_use]
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Self::Int(i) => Some(*i as f64),
            Self::Float(f) => Some(*f),
            Self::Bool(b) => Some(f64::from(u8::from(*b))),
            Self::Array(a) if a.len() == 1 => a.to_f64().first().copied(),
            _ => None,
        }
    }
}

fn resolve_global(module: &str, name: &str) -> Result<AllowedGlobal> {
    Ok(match (module, name) {
        ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => {
            AllowedGlobal::Reconstruct
        }
        ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => AllowedGlobal::Scalar,
        ("numpy", "ndarray") => AllowedGlobal::NdArrayClass,
        ("numpy", "dtype") => AllowedGlobal::DtypeClass,
        ("_codecs", "encode") => AllowedGlobal::Encode,
        ("__builtin__" | "builtins", "bytes") => AllowedGlobal::EmptyBytes,
        ("numpy.core.numeric" | "numpy._core.numeric", "_frombuffer") => AllowedGlobal::FromBuffer,
        _ => {
            return Err(PickleError::ForbiddenGlobal {
                module: module.to_owned(),
                name: name.to_owned(),
            });
        }
    })
}

/// A tuple of non-negative ints as an array shape.
fn shape_of(value: &Value) -> Option<Vec<usize>> {
    let Value::Tuple(dims) = value else {
        return None;
    };
    dims.iter()
        .map(|d| match d {
            Value::Int(n) if *n >= 0 => Some(*n as usize),
            _ => None,
        })
        .collect()
}

struct Machine<'a> {
    data: &'a [u8],
    position: usize,
    stack: Vec<Value>,
    marks: Vec<Vec<Value>>,
    memo: HashMap<u32, Value>,
}

impl Machine<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        let end = self
            .position
            .checked_add(n)
            .filter(|e| *e <= self.data.len())
            .ok_or(PickleError::Truncated {
                offset: self.data.len(),
            })?;
        let slice = &self.data[self.position..end];
        self.position = end;
        Ok(slice)
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        let mut a = [0; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn length(&mut self, n: u64) -> Result<usize> {
        usize::try_from(n)
            .ok()
            .filter(|n| *n <= self.data.len())
            .ok_or(PickleError::Truncated {
                offset: self.data.len(),
            })
    }

    fn malformed(&self, message: impl Into<String>) -> PickleError {
        PickleError::Malformed {
            offset: self.position,
            message: message.into(),
        }
    }

    fn pop(&mut self) -> Result<Value> {
        self.stack
            .pop()
            .ok_or_else(|| self.malformed("stack underflow"))
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>> {
        let above = std::mem::take(&mut self.stack);
        self.stack = self
            .marks
            .pop()
            .ok_or_else(|| self.malformed("no MARK to pop to"))?;
        Ok(above)
    }

    fn text(&mut self, n: usize) -> Result<String> {
        let bytes = self.take(n)?.to_vec();
        String::from_utf8(bytes).map_err(|_| self.malformed("string is not UTF-8"))
    }

    fn line(&mut self) -> Result<String> {
        let rest = &self.data[self.position..];
        let end = rest
            .iter()
            .position(|b| *b == b'\n')
            .ok_or(PickleError::Truncated {
                offset: self.data.len(),
            })?;
        let text = String::from_utf8_lossy(&rest[..end]).into_owned();
        self.position += end + 1;
        Ok(text)
    }

    fn push_global(&mut self, module: &str, name: &str) -> Result<()> {
        let global = resolve_global(module, name)?;
        self.stack.push(Value::Global(global));
        Ok(())
    }

    fn reduce(&self, callable: &Value, args: Value) -> Result<Value> {
        let Value::Tuple(args) = args else {
            return Err(self.malformed("REDUCE arguments are not a tuple"));
        };
        match callable {
            Value::Global(AllowedGlobal::Reconstruct) => Ok(Value::PendingArray),
            Value::Global(AllowedGlobal::DtypeClass) => match args.first() {
                Some(Value::Str(spec)) => Dtype::parse(spec).map(Value::Dtype).ok_or_else(|| {
                    self.malformed(format!(
                        "unsupported numpy dtype {spec:?} (numeric and bool dtypes are read)"
                    ))
                }),
                _ => Err(self.malformed("numpy.dtype without a type string")),
            },
            Value::Global(AllowedGlobal::Scalar) => match (args.first(), args.get(1)) {
                (Some(Value::Dtype(dtype)), Some(Value::Bytes(bytes)))
                    if bytes.len() == dtype.size =>
                {
                    let value = dtype.read(bytes);
                    Ok(if dtype.kind == 'f' {
                        Value::Float(value)
                    } else {
                        Value::Int(value as i64)
                    })
                }
                _ => Err(self.malformed("numpy scalar without dtype and bytes")),
            },
            Value::Global(AllowedGlobal::Encode) => match args.first() {
                // Protocol 2 writes bytes as _codecs.encode(latin-1 text, "latin1").
                Some(Value::Str(text)) => {
                    Ok(Value::Bytes(text.chars().map(|c| c as u32 as u8).collect()))
                }
                _ => Err(self.malformed("_codecs.encode without text")),
            },
            Value::Global(AllowedGlobal::FromBuffer) => self.array_from_buffer(&args),
            Value::Global(AllowedGlobal::EmptyBytes) if args.is_empty() => {
                Ok(Value::Bytes(Vec::new()))
            }
            _ => Err(self.malformed("REDUCE on something that is not an allowed global")),
        }
    }

    /// `_frombuffer(buffer, dtype, shape, order)`: numpy's protocol-5 array.
    fn array_from_buffer(&self, args: &[Value]) -> Result<Value> {
        let [buffer, dtype, shape, order] = args else {
            return Err(self.malformed("_frombuffer without (buffer, dtype, shape, order)"));
        };
        let (Value::Bytes(data), Value::Dtype(dtype)) = (buffer, dtype) else {
            return Err(self.malformed("_frombuffer without a byte buffer and a numeric dtype"));
        };
        let shape = shape_of(shape)
            .ok_or_else(|| self.malformed("_frombuffer shape is not a tuple of sizes"))?;
        let fortran_order = match order {
            Value::Str(o) if o == "F" => true,
            Value::Str(o) if o == "C" || o == "A" || o == "K" => false,
            _ => return Err(self.malformed("_frombuffer order is not 'C' or 'F'")),
        };
        self.array(*dtype, shape, fortran_order, data.clone())
    }

    /// An array whose data holds exactly its shape's elements.
    fn array(
        &self,
        dtype: Dtype,
        shape: Vec<usize>,
        fortran_order: bool,
        data: Vec<u8>,
    ) -> Result<Value> {
        let elements: usize = shape.iter().product();
        if data.len() != elements * dtype.size {
            return Err(self.malformed(format!(
                "array of shape {shape:?} and {}-byte elements has {} data bytes",
                dtype.size,
                data.len()
            )));
        }
        Ok(Value::Array(NdArray {
            dtype,
            shape,
            fortran_order,
            data,
        }))
    }

    fn build(&mut self, target: Value, state: Value) -> Result<Value> {
        match (target, state) {
            (Value::PendingArray, Value::Tuple(state)) if state.len() == 5 => {
                let shape = shape_of(&state[1])
                    .ok_or_else(|| self.malformed("array shape is not a tuple of sizes"))?;
                let Value::Dtype(dtype) = state[2] else {
                    return Err(
                        self.malformed("array without a numeric dtype (object arrays are refused)")
                    );
                };
                let fortran_order = matches!(state[3], Value::Bool(true));
                let data = match &state[4] {
                    Value::Bytes(b) => b.clone(),
                    Value::Str(s) => s.chars().map(|c| c as u32 as u8).collect(),
                    _ => {
                        return Err(self
                            .malformed("array data is not raw bytes (object arrays are refused)"));
                    }
                };
                self.array(dtype, shape, fortran_order, data)
            }
            (Value::Dtype(mut dtype), Value::Tuple(state)) => {
                if let Some(Value::Str(order)) = state.get(1) {
                    dtype.little_endian = order != ">";
                }
                Ok(Value::Dtype(dtype))
            }
            (Value::Dict(mut entries), Value::Dict(more)) => {
                entries.extend(more);
                Ok(Value::Dict(entries))
            }
            _ => Err(self.malformed("BUILD on an object grifdata does not rebuild")),
        }
    }

    #[allow(
        clippy::too_many_lines,
        reason = "one match arm per opcode reads best in one place"
    )]
    fn run(&mut self) -> Result<Value> {
        loop {
            let offset = self.position;
            let opcode = self.u8()?;
            match opcode {
                0x80 => {
                    let protocol = self.u8()?;
                    if !(2..=5).contains(&protocol) {
                        return Err(self.malformed(format!(
                            "pickle protocol {protocol}; protocols 2-5 are read"
                        )));
                    }
                }
                0x95 => {
                    self.u64()?;
                }
                b'.' => return self.pop(),
                b'(' => self.marks.push(std::mem::take(&mut self.stack)),
                b'}' => self.stack.push(Value::Dict(Vec::new())),
                b']' => self.stack.push(Value::List(Vec::new())),
                b')' => self.stack.push(Value::Tuple(Vec::new())),
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Value::Int(i64::from(v)));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.stack.push(Value::Int(i64::from(v)));
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.stack.push(Value::Int(i64::from(v)));
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    let bytes = self.take(n)?;
                    if n > 8 {
                        return Err(self.malformed("integer wider than 64 bits"));
                    }
                    let negative = bytes.last().is_some_and(|b| b & 0x80 != 0);
                    let mut buffer = if negative { [0xFF; 8] } else { [0; 8] };
                    buffer[..n].copy_from_slice(bytes);
                    self.stack.push(Value::Int(i64::from_le_bytes(buffer)));
                }
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0; 8];
                    a.copy_from_slice(b);
                    self.stack.push(Value::Float(f64::from_be_bytes(a)));
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let s = self.text(n)?;
                    self.stack.push(Value::Str(s));
                }
                b'X' => {
                    let n = self.u32()?;
                    let n = self.length(u64::from(n))?;
                    let s = self.text(n)?;
                    self.stack.push(Value::Str(s));
                }
                0x8d => {
                    let n = self.u64()?;
                    let n = self.length(n)?;
                    let s = self.text(n)?;
                    self.stack.push(Value::Str(s));
                }
                b'U' | b'C' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(b));
                }
                b'T' | b'B' => {
                    let n = self.u32()?;
                    let n = self.length(u64::from(n))?;
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(b));
                }
                // NEXT_BUFFER: a buffer passed out of band, which a file never holds.
                0x97 => {
                    return Err(self.malformed(
                        "an out-of-band buffer (NEXT_BUFFER): the pickle was written with a buffer_callback and is not complete on its own",
                    ));
                }
                // READONLY_BUFFER: the buffer on the stack is read-only; it is copied anyway.
                0x98 => {}
                0x8e | 0x96 => {
                    let n = self.u64()?;
                    let n = self.length(n)?;
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(b));
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = usize::from(opcode - 0x84);
                    if self.stack.len() < n {
                        return Err(self.malformed("stack underflow in TUPLE"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.stack.push(Value::Tuple(items));
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::List(items));
                }
                b'a' => {
                    let item = self.pop()?;
                    match self.stack.last_mut() {
                        Some(Value::List(list)) => list.push(item),
                        _ => return Err(self.malformed("APPEND to a non-list")),
                    }
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    match self.stack.last_mut() {
                        Some(Value::List(list)) => list.extend(items),
                        _ => return Err(self.malformed("APPENDS to a non-list")),
                    }
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let mut entries = Vec::new();
                    let mut iter = items.into_iter();
                    while let (Some(k), Some(v)) = (iter.next(), iter.next()) {
                        entries.push((k, v));
                    }
                    self.stack.push(Value::Dict(entries));
                }
                b's' => {
                    let value = self.pop()?;
                    let key = self.pop()?;
                    match self.stack.last_mut() {
                        Some(Value::Dict(entries)) => entries.push((key, value)),
                        _ => return Err(self.malformed("SETITEM on a non-dict")),
                    }
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let Some(Value::Dict(entries)) = self.stack.last_mut() else {
                        return Err(self.malformed("SETITEMS on a non-dict"));
                    };
                    let mut iter = items.into_iter();
                    while let (Some(k), Some(v)) = (iter.next(), iter.next()) {
                        entries.push((k, v));
                    }
                }
                0x94 => {
                    let value = self
                        .stack
                        .last()
                        .cloned()
                        .ok_or_else(|| self.malformed("MEMOIZE on an empty stack"))?;
                    self.memo.insert(self.memo.len() as u32, value);
                }
                b'q' => {
                    let key = u32::from(self.u8()?);
                    let value = self
                        .stack
                        .last()
                        .cloned()
                        .ok_or_else(|| self.malformed("BINPUT on an empty stack"))?;
                    self.memo.insert(key, value);
                }
                b'r' => {
                    let key = self.u32()?;
                    let value = self
                        .stack
                        .last()
                        .cloned()
                        .ok_or_else(|| self.malformed("LONG_BINPUT on an empty stack"))?;
                    self.memo.insert(key, value);
                }
                b'h' | b'j' => {
                    let key = if opcode == b'h' {
                        u32::from(self.u8()?)
                    } else {
                        self.u32()?
                    };
                    let value = self.memo.get(&key).cloned().ok_or_else(|| {
                        self.malformed(format!("memo key {key} was never stored"))
                    })?;
                    self.stack.push(value);
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.push_global(&module, &name)?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Value::Str(module), Value::Str(name)) = (module, name) else {
                        return Err(self.malformed("STACK_GLOBAL needs two strings"));
                    };
                    self.push_global(&module, &name)?;
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let value = self.reduce(&callable, args)?;
                    self.stack.push(value);
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.pop()?;
                    let value = self.build(target, state)?;
                    self.stack.push(value);
                }
                b'0' => {
                    self.pop()?;
                }
                _ => return Err(PickleError::UnknownOpcode { opcode, offset }),
            }
        }
    }
}

/// Decodes a pickle.
pub fn load(data: &[u8]) -> Result<Value> {
    Machine {
        data,
        position: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    }
    .run()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_code_execution() {
        // pickle.dumps of os.system("true") at protocol 4, by hand: STACK_GLOBAL os.system.
        let evil = b"\x80\x04\x8c\x02os\x8c\x06system\x93\x8c\x04true\x85R.";
        let error = load(evil).unwrap_err();
        assert_eq!(
            error,
            PickleError::ForbiddenGlobal {
                module: "os".into(),
                name: "system".into()
            }
        );
        assert!(error.to_string().contains("refuses"));
        // Protocol 2 GLOBAL form as well.
        assert!(matches!(
            load(b"\x80\x02cbuiltins\neval\n."),
            Err(PickleError::ForbiddenGlobal { .. })
        ));
    }

    #[test]
    fn reads_plain_values() {
        // pickle.dumps({'a': [1, 2.5, None, True], 'b': (b'x', 'y')}, protocol=4)
        let data = b"\x80\x04\x95#\x00\x00\x00\x00\x00\x00\x00}\x94(\x8c\x01a\x94]\x94(K\x01G@\x04\x00\x00\x00\x00\x00\x00N\x88e\x8c\x01b\x94C\x01x\x94\x8c\x01y\x94\x86\x94u.";
        let value = load(data).unwrap();
        assert_eq!(
            value.get("a"),
            Some(&Value::List(vec![
                Value::Int(1),
                Value::Float(2.5),
                Value::None,
                Value::Bool(true)
            ]))
        );
        assert_eq!(
            value.get("b"),
            Some(&Value::Tuple(vec![
                Value::Bytes(b"x".to_vec()),
                Value::Str("y".into())
            ]))
        );
    }

    #[test]
    fn truncation_is_reported() {
        let data = b"\x80\x04\x8c\x05abc";
        assert!(matches!(load(data), Err(PickleError::Truncated { .. })));
    }

    #[test]
    fn fortran_order_is_transposed() {
        let dtype = Dtype::parse("<i2").unwrap();
        // [[1, 2, 3], [4, 5, 6]] stored column-major: 1 4 2 5 3 6.
        let data: Vec<u8> = [1_i16, 4, 2, 5, 3, 6]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let array = NdArray {
            dtype,
            shape: vec![2, 3],
            fortran_order: true,
            data,
        };
        assert_eq!(array.to_f64(), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let big = Dtype::parse(">f4").unwrap();
        assert!((big.read(&1.5_f32.to_be_bytes()) - 1.5).abs() < 1e-12);
    }
}
