//! Scaled dot-product attention over Burn's fused `attention` op, with grouped (multi-query)
//! key/value heads and an additive bias.

use burn::tensor::Tensor;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;

/// `softmax(q·kᵀ·scale + bias)·v` with `kv_heads` key/value heads shared by groups of query
/// heads (1 = multi-query attention, as in Gemma-2B).
///
/// # Shapes
/// - `q`: `[B, H, Lq, D]`; `k`, `v`: `[B, KV, Lk, D]` with `H % KV == 0`
/// - `bias`: `[B, 1, Lq, Lk]`, broadcast over heads
/// - returns `[B, H, Lq, D]`
pub fn grouped_attention(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    bias: Option<Tensor<4>>,
    scale: f64,
) -> Tensor<4> {
    let [b, h, lq, _] = q.dims();
    let [_, kv, lk, d] = k.dims();
    let (k, v) = if kv == h {
        (k, v)
    } else {
        let group = h / kv;
        let widen = |t: Tensor<4>| {
            t.reshape([b, kv, 1, lk, d])
                .expand([b, kv, group, lk, d])
                .reshape([b, h, lk, d])
        };
        (widen(k), widen(v))
    };
    let bias = bias.map(|m| m.expand([b, h, lq, lk]));
    let options = AttentionModuleOptions {
        scale: Some(scale),
        softcap: None,
        is_causal: false,
    };
    attention(q, k, v, None, bias, options)
}
