//! The GGUF metadata the tokenizer is built from, read with llama.cpp's own GGUF reader (the engine already
//! links it), so no second tensor library is built for a few arrays of strings.
//!
//! llama.cpp aborts the process when an accessor is used on a value of another type, so every accessor here
//! checks the stored type first and answers a wrong one with an error naming the key.

use crate::error::LlmError;
use llama_cpp_sys_2 as sys;
use std::ffi::{CStr, CString};
use std::path::Path;

/// An open GGUF file's metadata (its tensors are not loaded).
pub struct GgufMetadata {
    ctx: std::ptr::NonNull<sys::gguf_context>,
    path: String,
}

impl GgufMetadata {
    /// Reads the metadata of the GGUF file at `path`.
    pub fn open(path: &Path) -> Result<Self, LlmError> {
        super::llama()?; // llama.cpp's reason for refusing a file then goes to the log, not to raw stderr
        let shown = path.display().to_string();
        let c_path = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| LlmError::Setup(format!("{shown}: the path holds a NUL byte")))?;
        let params = sys::gguf_init_params { no_alloc: true, ctx: std::ptr::null_mut() };
        // SAFETY: `c_path` is a valid C string for the call; with `no_alloc` and no ggml context requested,
        // llama.cpp only parses the header and returns an owned context, or null on any failure.
        let ctx = unsafe { sys::gguf_init_from_file(c_path.as_ptr(), params) };
        let ctx = std::ptr::NonNull::new(ctx).ok_or_else(|| {
            LlmError::Setup(format!("{shown} is not a readable GGUF file (llama.cpp's log says why)"))
        })?;
        Ok(Self { ctx, path: shown })
    }

    fn err(&self, key: &str, what: &str) -> LlmError {
        LlmError::Setup(format!("{}: {key} {what}", self.path))
    }

    /// The index of an array `key` whose elements are of type `element`; None when the key is absent.
    fn array(&self, key: &str, element: sys::gguf_type) -> Result<Option<i64>, LlmError> {
        let c_key = CString::new(key).map_err(|_| self.err(key, "is not a valid key"))?;
        // SAFETY: the context is live (owned by self) and `c_key` is a valid C string.
        let id = unsafe { sys::gguf_find_key(self.ctx.as_ptr(), c_key.as_ptr()) };
        if id < 0 {
            return Ok(None);
        }
        // SAFETY: `id` is a valid key index of this context; the type getters accept any index in range.
        let (kind, inner) = unsafe {
            let kind = sys::gguf_get_kv_type(self.ctx.as_ptr(), id);
            (kind, (kind == sys::GGUF_TYPE_ARRAY).then(|| sys::gguf_get_arr_type(self.ctx.as_ptr(), id)))
        };
        match inner {
            Some(t) if t == element => Ok(Some(id)),
            Some(t) => Err(self.err(key, &format!("is an array of {}, not of {}", type_name(t), type_name(element)))),
            None => Err(self.err(key, &format!("is a {}, not an array of {}", type_name(kind), type_name(element)))),
        }
    }

    /// The array of strings under `key`.
    pub fn strings(&self, key: &str) -> Result<Vec<String>, LlmError> {
        let id = self.array(key, sys::GGUF_TYPE_STRING)?.ok_or_else(|| self.err(key, "is missing"))?;
        // SAFETY: `id` is an array of strings (checked above), so `gguf_get_arr_str` is defined for every
        // index below `gguf_get_arr_n`; each returned pointer is a NUL-terminated string owned by the context.
        unsafe {
            let n = sys::gguf_get_arr_n(self.ctx.as_ptr(), id);
            (0..n)
                .map(|i| {
                    let s = sys::gguf_get_arr_str(self.ctx.as_ptr(), id, i);
                    if s.is_null() {
                        return Err(self.err(key, &format!("has no string at {i}")));
                    }
                    Ok(CStr::from_ptr(s).to_string_lossy().into_owned())
                })
                .collect()
        }
    }

    /// The array of 32-bit integers under `key`, or None when the file has none.
    pub fn i32s(&self, key: &str) -> Result<Option<Vec<i32>>, LlmError> {
        let Some(id) = self.array(key, sys::GGUF_TYPE_INT32)? else { return Ok(None) };
        // SAFETY: `id` is an array of int32 (checked above): its data is `gguf_get_arr_n` contiguous i32s
        // owned by the context, copied out before the context can be freed.
        // Read as bytes: the API promises no alignment for the data.
        unsafe {
            let n = sys::gguf_get_arr_n(self.ctx.as_ptr(), id);
            if n == 0 {
                return Ok(Some(Vec::new())); // an empty array has no data pointer
            }
            let data = sys::gguf_get_arr_data(self.ctx.as_ptr(), id).cast::<u8>();
            if data.is_null() {
                return Err(self.err(key, "has no data"));
            }
            let bytes = std::slice::from_raw_parts(data, n * std::mem::size_of::<i32>());
            Ok(Some(bytes.chunks_exact(4).map(|b| i32::from_ne_bytes([b[0], b[1], b[2], b[3]])).collect()))
        }
    }

    /// Every tensor's name and ggml type name (`q4_1`, `f16`, ...), in the file's order: what a prepared
    /// model holds, without loading it.
    pub fn tensor_types(&self) -> Vec<(String, String)> {
        let name = |p: *const std::os::raw::c_char| {
            // SAFETY: a non-null pointer from these getters is a NUL-terminated string llama.cpp keeps alive
            // (the context's tensor names, ggml's static type names).
            if p.is_null() {
                String::new()
            } else {
                unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
            }
        };
        // SAFETY: the context is live and every index is below its tensor count.
        unsafe {
            (0..sys::gguf_get_n_tensors(self.ctx.as_ptr()))
                .map(|i| {
                    let kind = sys::gguf_get_tensor_type(self.ctx.as_ptr(), i);
                    (name(sys::gguf_get_tensor_name(self.ctx.as_ptr(), i)), name(sys::ggml_type_name(kind)))
                })
                .collect()
        }
    }
}

impl Drop for GgufMetadata {
    fn drop(&mut self) {
        // SAFETY: the context was returned by `gguf_init_from_file` and is freed exactly once, here.
        unsafe { sys::gguf_free(self.ctx.as_ptr()) }
    }
}

/// A GGUF value type's name as llama.cpp gives it (`str`, `arr`, `i32`, ...), for errors.
fn type_name(kind: sys::gguf_type) -> String {
    // SAFETY: gguf_type_name returns a static string for every type, or null for an unknown one.
    let name = unsafe { sys::gguf_type_name(kind) };
    if name.is_null() {
        format!("type {kind}")
    } else {
        unsafe { CStr::from_ptr(name) }.to_string_lossy().into_owned()
    }
}
