//! Logit lens on text latents: each text-slot row of 𝒯 at a layer is matched by cosine
//! similarity against every row of the (unscaled) token-embedding table; the argmax per slot
//! is a token id. At layer 0 (the scaled embeddings themselves) this returns the prompt.

use burn::tensor::Tensor;
use pi0_model::Pi0;

use crate::capture::text_offset;
use crate::error::SteerError;
use crate::latent::TextLatent;

/// Token ids of the first `slots` text slots of `latent` at `layer`.
pub fn decode_ids(
    model: &Pi0,
    latent: &TextLatent,
    layer: usize,
    slots: usize,
) -> Result<Vec<u32>, SteerError> {
    if layer >= latent.layers() {
        return Err(SteerError::Config(format!(
            "layer {layer} is out of range: the latent has layers 0..{}",
            latent.layers() - 1
        )));
    }
    let device = model.state_proj.weight.val().device();
    let w = latent.width;
    let rows = latent.text_rows(layer, text_offset(model), slots);
    let x = Tensor::<2>::from_data(burn::tensor::TensorData::new(rows, [slots, w]), &device);
    let table = model
        .vlm
        .embed_tokens
        .as_ref()
        .expect("the VLM has an embedding table")
        .weight
        .val()
        .cast(burn::tensor::DType::F32);
    let norm = |t: Tensor<2>| {
        let n = t.clone().square().sum_dim(1).sqrt().clamp_min(1e-12);
        t / n
    };
    let sims = norm(x).matmul(norm(table).transpose());
    let ids: Vec<i64> = sims
        .argmax(1)
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .expect("ids");
    Ok(ids.into_iter().map(|i| i as u32).collect())
}

/// An obscure prompt from the lens: BOS, the decoded ids of the slots after BOS, and `newline`.
pub fn obscure_prompt(ids: &[u32], bos: u32, newline: u32) -> Vec<u32> {
    let mut out = vec![bos];
    out.extend(
        ids.iter()
            .skip(1)
            .copied()
            .filter(|i| *i != newline && *i != 0),
    );
    out.push(newline);
    out
}
