//! The embedded model's forward pass: a llama-architecture decoder (SmolLM2 is one) over candle's tensor
//! operations, with a key/value cache that is allocated ahead and cut back in place.
//!
//! Why not candle-transformers' quantized llama: its cache is rebuilt by concatenation on every token (a
//! copy of the whole cache, per layer, per token) and widened to every query head (`repeat_kv`, three more
//! copies for this model's 9 query and 3 key/value heads). Here a token's keys and values are written once
//! into room kept for them, queries are grouped by the key/value head they share, and going back to any
//! earlier length costs nothing, which is what reusing a shared prompt prefix needs.

use candle_core::quantized::{gguf_file, QMatMul};
use candle_core::{DType, Device, Module, Result, Tensor};
use std::io::{Read, Seek};

/// Positions the cache makes room for at first; it doubles when a prompt needs more.
const INITIAL_CAPACITY: usize = 2048;

struct Layer {
    attn_norm: Tensor,
    wq: QMatMul,
    wk: QMatMul,
    wv: QMatMul,
    wo: QMatMul,
    ffn_norm: Tensor,
    gate: QMatMul,
    up: QMatMul,
    down: QMatMul,
}

/// Keys and values of every layer for the positions `0..len`; room for `capacity` positions.
#[derive(Clone)]
pub struct KvCache {
    /// Per layer: keys and values, each `(1, kv_heads, capacity, head_dim)`.
    layers: Vec<(Tensor, Tensor)>,
    len: usize,
    capacity: usize,
}

impl KvCache {
    /// How many positions it holds.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds nothing yet (a fresh cache, or one cut back to the start).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Room it has (positions) before it must grow.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Forgets every position from `len` on (their room is overwritten later).
    pub fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }

    /// A copy of the first `len` positions with room for `room` (at least `len`): a snapshot that later
    /// writes to `self` leave untouched, or a working cache restored from one.
    pub fn copy_prefix(&self, len: usize, room: usize) -> Result<Self> {
        let len = len.min(self.len);
        let capacity = room.max(len).max(1);
        let layers = self
            .layers
            .iter()
            .map(|(k, v)| {
                let fresh = |t: &Tensor| -> Result<Tensor> {
                    let (b, h, _, d) = t.dims4()?;
                    let copy = Tensor::zeros((b, h, capacity, d), t.dtype(), t.device())?;
                    if len > 0 {
                        copy.slice_set(&t.narrow(2, 0, len)?.contiguous()?, 2, 0)?;
                    }
                    Ok(copy)
                };
                Ok((fresh(k)?, fresh(v)?))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers, len, capacity })
    }

    /// Makes room for `needed` positions, doubling the capacity as often as it takes.
    fn reserve(&mut self, needed: usize) -> Result<()> {
        if needed <= self.capacity {
            return Ok(());
        }
        let mut capacity = self.capacity.max(1);
        while capacity < needed {
            capacity *= 2;
        }
        for (k, v) in self.layers.iter_mut() {
            for t in [k, v] {
                let (b, h, _, d) = t.dims4()?;
                let room = Tensor::zeros((b, h, capacity, d), t.dtype(), t.device())?;
                if self.len > 0 {
                    room.slice_set(&t.narrow(2, 0, self.len)?.contiguous()?, 2, 0)?;
                }
                *t = room;
            }
        }
        self.capacity = capacity;
        Ok(())
    }
}

/// The weights and shape of the model, shared by every cache.
pub struct Llama {
    embeddings: Tensor,
    layers: Vec<Layer>,
    norm: Tensor,
    output: QMatMul,
    heads: usize,
    kv_heads: usize,
    head_dim: usize,
    eps: f64,
    rope_base: f32,
    rope_dim: usize,
    /// Rotary tables for positions `0..cos.dim(0)`, grown with the cache.
    cos: Tensor,
    sin: Tensor,
    device: Device,
}

fn metadata_u32(content: &gguf_file::Content, key: &str) -> Result<usize> {
    match content.metadata.get(key) {
        Some(v) => Ok(v.to_u32()? as usize),
        None => candle_core::bail!("the model file has no {key}"),
    }
}

fn rope_tables(dim: usize, base: f32, positions: usize, device: &Device) -> Result<(Tensor, Tensor)> {
    let inverse: Vec<f32> = (0..dim).step_by(2).map(|i| 1.0 / base.powf(i as f32 / dim as f32)).collect();
    let inverse = Tensor::new(inverse.as_slice(), device)?.reshape((1, dim / 2))?;
    let positions = Tensor::arange(0u32, positions as u32, device)?.to_dtype(DType::F32)?.reshape((positions, 1))?;
    let angles = positions.matmul(&inverse)?;
    Ok((angles.cos()?, angles.sin()?))
}

impl Llama {
    /// Reads a llama-architecture GGUF. F16 and F32 tensors become dense f32 weights (candle widens them on
    /// load), others stay quantised.
    pub fn from_gguf<R: Read + Seek>(content: &gguf_file::Content, reader: &mut R, device: &Device) -> Result<Self> {
        let arch = content.metadata.get("general.architecture").and_then(|v| v.to_string().ok()).cloned();
        if arch.as_deref() != Some("llama") {
            candle_core::bail!("expected a llama-architecture model, found {arch:?}");
        }
        let heads = metadata_u32(content, "llama.attention.head_count")?;
        let kv_heads = metadata_u32(content, "llama.attention.head_count_kv")?;
        let blocks = metadata_u32(content, "llama.block_count")?;
        let width = metadata_u32(content, "llama.embedding_length")?;
        let rope_dim = metadata_u32(content, "llama.rope.dimension_count")?;
        let eps = match content.metadata.get("llama.attention.layer_norm_rms_epsilon") {
            Some(v) => f64::from(v.to_f32()?),
            None => 1e-5,
        };
        let rope_base = content.metadata.get("llama.rope.freq_base").and_then(|v| v.to_f32().ok()).unwrap_or(10_000.0);
        if heads % kv_heads != 0 || width % heads != 0 {
            candle_core::bail!("{heads} query heads do not divide among {kv_heads} key/value heads or width {width}");
        }
        let mut tensor = |name: &str| content.tensor(reader, name, device);
        let embeddings_q = tensor("token_embd.weight")?;
        let embeddings = embeddings_q.dequantize(device)?;
        let norm = tensor("output_norm.weight")?.dequantize(device)?;
        let output = match tensor("output.weight") {
            Ok(t) => QMatMul::from_qtensor(t)?,
            Err(_) => QMatMul::from_qtensor(embeddings_q)?, // tied to the embeddings
        };
        let mut layers = Vec::with_capacity(blocks);
        for i in 0..blocks {
            let mut w = |part: &str| tensor(&format!("blk.{i}.{part}.weight"));
            layers.push(Layer {
                attn_norm: w("attn_norm")?.dequantize(device)?,
                wq: QMatMul::from_qtensor(w("attn_q")?)?,
                wk: QMatMul::from_qtensor(w("attn_k")?)?,
                wv: QMatMul::from_qtensor(w("attn_v")?)?,
                wo: QMatMul::from_qtensor(w("attn_output")?)?,
                ffn_norm: w("ffn_norm")?.dequantize(device)?,
                gate: QMatMul::from_qtensor(w("ffn_gate")?)?,
                up: QMatMul::from_qtensor(w("ffn_up")?)?,
                down: QMatMul::from_qtensor(w("ffn_down")?)?,
            });
        }
        let (cos, sin) = rope_tables(rope_dim, rope_base, INITIAL_CAPACITY, device)?;
        Ok(Self {
            embeddings,
            layers,
            norm,
            output,
            heads,
            kv_heads,
            head_dim: width / heads,
            eps,
            rope_base,
            rope_dim,
            cos,
            sin,
            device: device.clone(),
        })
    }

    /// An empty cache for this model.
    pub fn new_cache(&self) -> Result<KvCache> {
        let room = || Tensor::zeros((1, self.kv_heads, INITIAL_CAPACITY, self.head_dim), DType::F32, &self.device);
        let layers = (0..self.layers.len()).map(|_| Ok((room()?, room()?))).collect::<Result<Vec<_>>>()?;
        Ok(KvCache { layers, len: 0, capacity: INITIAL_CAPACITY })
    }

    /// Runs `ids` at the positions after the cache's, appends their keys and values, and returns the
    /// next-token logits after the last of them, `(1, vocabulary)`.
    pub fn forward(&mut self, ids: &[u32], cache: &mut KvCache) -> Result<Tensor> {
        let (pos, n) = (cache.len, ids.len());
        if n == 0 {
            candle_core::bail!("no tokens to run");
        }
        cache.reserve(pos + n)?;
        if self.cos.dim(0)? < pos + n {
            let (cos, sin) = rope_tables(self.rope_dim, self.rope_base, cache.capacity, &self.device)?;
            (self.cos, self.sin) = (cos, sin);
        }
        let cos = self.cos.narrow(0, pos, n)?;
        let sin = self.sin.narrow(0, pos, n)?;
        let total = pos + n;
        // Row i (position pos + i) sees the columns up to pos + i.
        let mask = if n == 1 {
            None
        } else {
            let rows: Vec<f32> = (0..n)
                .flat_map(|i| (0..total).map(move |j| if j <= pos + i { 0.0 } else { f32::NEG_INFINITY }))
                .collect();
            // One copy per query head of a group, so that adding it broadcasts over leading dims only.
            Some(Tensor::from_vec(rows, (n, total), &self.device)?.repeat((self.heads / self.kv_heads, 1))?)
        };
        let groups = self.heads / self.kv_heads;
        let scale = 1.0 / (self.head_dim as f64).sqrt();
        let mut x = self.embeddings.index_select(&Tensor::new(ids, &self.device)?, 0)?.unsqueeze(0)?;
        for (layer, (k_room, v_room)) in self.layers.iter().zip(cache.layers.iter_mut()) {
            let h = candle_nn::ops::rms_norm(&x, &layer.attn_norm, self.eps as f32)?;
            let q = layer.wq.forward(&h)?.reshape((1, n, self.heads, self.head_dim))?.transpose(1, 2)?.contiguous()?;
            let k =
                layer.wk.forward(&h)?.reshape((1, n, self.kv_heads, self.head_dim))?.transpose(1, 2)?.contiguous()?;
            let v =
                layer.wv.forward(&h)?.reshape((1, n, self.kv_heads, self.head_dim))?.transpose(1, 2)?.contiguous()?;
            let q = candle_nn::rotary_emb::rope_i(&q, &cos, &sin)?;
            let k = candle_nn::rotary_emb::rope_i(&k, &cos, &sin)?;
            k_room.slice_set(&k, 2, pos)?;
            v_room.slice_set(&v, 2, pos)?;
            // A prompt's many rows multiply faster against contiguous keys and values (the copy is small
            // beside the product); one decoded token reads the cache in place.
            let (keys, values) = if n > 1 {
                (k_room.narrow(2, 0, total)?.contiguous()?, v_room.narrow(2, 0, total)?.contiguous()?)
            } else {
                (k_room.narrow(2, 0, total)?, v_room.narrow(2, 0, total)?)
            };
            // The query heads that share a key/value head, side by side: (1, kv_heads, groups * n, head_dim).
            let q = q.reshape((1, self.kv_heads, groups * n, self.head_dim))?;
            let scores = (q.matmul(&keys.t()?)? * scale)?;
            let scores = match &mask {
                None => scores,
                Some(mask) => scores.broadcast_add(mask)?,
            };
            let weights = candle_nn::ops::softmax_last_dim(&scores)?;
            let attended = weights.matmul(&values)?; // (1, kv_heads, groups * n, head_dim)
            let attended = attended.reshape((1, self.heads, n, self.head_dim))?.transpose(1, 2)?.reshape((
                1,
                n,
                self.heads * self.head_dim,
            ))?;
            x = (x + layer.wo.forward(&attended)?)?;
            let h = candle_nn::ops::rms_norm(&x, &layer.ffn_norm, self.eps as f32)?;
            let gated = (candle_nn::ops::silu(&layer.gate.forward(&h)?)? * layer.up.forward(&h)?)?;
            x = (x + layer.down.forward(&gated)?)?;
        }
        cache.len = total;
        let last = x.narrow(1, n - 1, 1)?.squeeze(1)?;
        let last = candle_nn::ops::rms_norm(&last, &self.norm, self.eps as f32)?;
        self.output.forward(&last)?.to_dtype(DType::F32)
    }
}
