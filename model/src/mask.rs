//! The attention rule of π0 (big_vision's prefix-LM mask) and the token positions.
//!
//! Every token carries a block counter `c = cumsum(ar)`; query `i` may attend key `j` iff
//! `c[j] <= c[i]` and both are valid. Disallowed pairs get a large *finite* negative bias, so
//! a query whose every key is masked (a padded text token) comes out as uniform attention
//! over all keys, exactly as the references compute it, never NaN.

use burn::tensor::{Bool, Int, Tensor};

/// The additive bias the references use for a disallowed pair.
pub const MASKED_BIAS: f32 = -2.381_976_3e38;

/// `allowed[b, i, j] = c[b, j] <= c[b, i] && pad[b, i] && pad[b, j]` with `c = cumsum(ar)`.
///
/// # Shapes
/// - `pad`, `ar`: `[B, T]` (valid token, starts a new block)
/// - returns `[B, T, T]`
pub fn make_attn_mask(pad: Tensor<2, Bool>, ar: Tensor<2, Bool>) -> Tensor<3, Bool> {
    let [b, t] = pad.dims();
    let c = ar.int().cumsum(1);
    let keys = c.clone().reshape([b, 1, t]).expand([b, t, t]);
    let queries = c.reshape([b, t, 1]).expand([b, t, t]);
    let causal = keys.lower_equal(queries);
    let pad_q = pad.clone().reshape([b, t, 1]).expand([b, t, t]);
    let pad_k = pad.reshape([b, 1, t]).expand([b, t, t]);
    causal.bool_and(pad_q).bool_and(pad_k)
}

/// Turns a boolean mask `[B, Q, K]` into the additive bias `[B, 1, Q, K]` (0 where allowed).
pub fn mask_to_bias(allowed: Tensor<3, Bool>) -> Tensor<4> {
    let [b, q, k] = allowed.dims();
    Tensor::<3>::zeros([b, q, k], &allowed.device())
        .mask_fill(allowed.bool_not(), MASKED_BIAS)
        .reshape([b, 1, q, k])
}

/// [`mask_to_bias`] in `dtype`. f16 cannot hold the references' −2.38e38 (it would become −∞,
/// and a fully masked row would turn into NaN), so there the bias is −3e4: far below any logit,
/// yet finite after adding one.
pub fn mask_to_bias_in(allowed: Tensor<3, Bool>, dtype: burn::tensor::DType) -> Tensor<4> {
    if dtype == burn::tensor::DType::F16 {
        let [b, q, k] = allowed.dims();
        Tensor::<3>::zeros([b, q, k], &allowed.device())
            .mask_fill(allowed.bool_not(), -3.0e4)
            .reshape([b, 1, q, k])
            .cast(dtype)
    } else {
        mask_to_bias(allowed).cast(dtype)
    }
}

/// Positions `cumsum(pad) - 1`: padding repeats the previous id and a masked camera does not
/// advance the count.
pub fn positions_from_pad(pad: Tensor<2, Bool>) -> Tensor<2, Int> {
    pad.int().cumsum(1).sub_scalar(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn bools(rows: &[&[u8]], device: &Device) -> Tensor<2, Bool> {
        let data: Vec<Vec<bool>> = rows
            .iter()
            .map(|r| r.iter().map(|x| *x == 1).collect())
            .collect();
        let t = data[0].len();
        let flat: Vec<bool> = data.concat();
        Tensor::<1, Bool>::from_data(flat.as_slice(), device).reshape([rows.len(), t])
    }

    #[test]
    fn prefix_state_actions_follow_the_block_rule() {
        let device = Device::flex();
        // prefix of 3 (last one padding), state, two actions
        let pad = bools(&[&[1, 1, 0, 1, 1, 1]], &device);
        let ar = bools(&[&[0, 0, 0, 1, 1, 0]], &device);
        let m: Vec<bool> = make_attn_mask(pad, ar).into_data().try_into_vec().unwrap();
        let row = |i: usize| {
            m[i * 6..(i + 1) * 6]
                .iter()
                .map(|x| *x as u8)
                .collect::<Vec<_>>()
        };
        assert_eq!(row(0), [1, 1, 0, 0, 0, 0]); // prefix: bidirectional, no suffix
        assert_eq!(row(2), [0, 0, 0, 0, 0, 0]); // padding query sees nothing
        assert_eq!(row(3), [1, 1, 0, 1, 0, 0]); // state: prefix + itself
        assert_eq!(row(4), [1, 1, 0, 1, 1, 1]); // actions: everything valid
        assert_eq!(row(5), [1, 1, 0, 1, 1, 1]);
    }

    #[test]
    fn positions_skip_padding() {
        let device = Device::flex();
        let pad = bools(&[&[1, 0, 1, 1, 0]], &device);
        let p: Vec<i64> = positions_from_pad(pad)
            .into_data()
            .convert::<i64>()
            .try_into_vec()
            .unwrap();
        assert_eq!(p, [0, 0, 1, 2, 2]);
    }

    #[test]
    fn fully_masked_rows_attend_uniformly() {
        use burn::tensor::module::attention;
        use burn::tensor::ops::AttentionModuleOptions;
        let device = Device::flex();
        let pad = bools(&[&[1, 0]], &device);
        let ar = bools(&[&[0, 0]], &device);
        let bias = mask_to_bias(make_attn_mask(pad, ar));
        let q = Tensor::<4>::from_floats([[[[1.0], [2.0]]]], &device);
        let v = Tensor::<4>::from_floats([[[[10.0], [20.0]]]], &device);
        let out = attention(
            q.clone(),
            q,
            v,
            None,
            Some(bias),
            AttentionModuleOptions::default(),
        );
        let out: Vec<f32> = out.into_data().try_into_vec().unwrap();
        assert_eq!(out[0], 10.0);
        assert!((out[1] - 15.0).abs() < 1e-5, "{out:?}");
    }
}
