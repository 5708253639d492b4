//! Scaled dot-product attention over Burn's `attention` op, with grouped (multi-query)
//! key/value heads and an additive bias.

use burn::tensor::Tensor;
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;

/// `softmax(q·kᵀ·scale + bias)·v` with `kv_heads` key/value heads shared by groups of query
/// heads (1 = multi-query attention, as in Gemma-2B).
///
/// The query heads of a group are folded into the query axis (`[B, KV, G·Lq, D]`), so the
/// keys and values are never copied per head; only the (smaller) bias is repeated.
///
/// # Shapes
/// - `q`: `[B, H, Lq, D]`; `k`, `v`: `[B, KV, Lk, D]` with `H % KV == 0`
/// - `bias`: `[B, 1, Lq, Lk]`, shared by all heads
/// - returns `[B, H, Lq, D]`
pub fn grouped_attention(
    q: Tensor<4>,
    k: Tensor<4>,
    v: Tensor<4>,
    bias: Option<Tensor<4>>,
    scale: f64,
) -> Tensor<4> {
    let [b, h, lq, d] = q.dims();
    let [_, kv, lk, _] = k.dims();
    let group = h / kv;
    let q = q.reshape([b, kv, group * lq, d]);
    let bias = bias.map(|m| {
        if group == 1 && kv == 1 {
            m
        } else {
            m.reshape([b, 1, 1, lq, lk])
                .expand([b, kv, group, lq, lk])
                .reshape([b, kv, group * lq, lk])
        }
    });
    let options = AttentionModuleOptions {
        scale: Some(scale),
        softcap: None,
        is_causal: false,
    };
    attention(q, k, v, None, bias, options).reshape([b, h, lq, d])
}
