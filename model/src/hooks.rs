//! Hooks on the residual stream: read or rewrite the hidden state entering every layer.
//!
//! This is the capture and injection point of text-latent steering. A hook is an explicit
//! argument of the forward passes (`None` costs nothing) rather than hidden global state.

use burn::tensor::Tensor;

/// Which token stream a hidden state belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Image and text tokens, through PaliGemma's weights.
    Prefix,
    /// State and action tokens, through the action expert's weights.
    Suffix,
}

/// Sees the residual stream at the input of each layer `0..depth` and, with
/// `layer == depth`, the last layer's output before the final norm.
pub trait LayerHook {
    /// Returns the hidden state to continue with; return `hidden` unchanged to only observe.
    ///
    /// # Shapes
    /// - `hidden`: `[B, L, width]` of `stream`
    fn layer_input(&mut self, stream: Stream, layer: usize, hidden: Tensor<3>) -> Tensor<3>;
}

/// Records every hidden state it sees, per stream, in call order.
#[derive(Debug, Default)]
pub struct RecordHook {
    /// Prefix states, entry `i` entering layer `i`, last one before the final norm.
    pub prefix: Vec<Tensor<3>>,
    /// Suffix states, same convention, appended at every pass that runs the expert.
    pub suffix: Vec<Tensor<3>>,
}

impl LayerHook for RecordHook {
    fn layer_input(&mut self, stream: Stream, _layer: usize, hidden: Tensor<3>) -> Tensor<3> {
        match stream {
            Stream::Prefix => self.prefix.push(hidden.clone()),
            Stream::Suffix => self.suffix.push(hidden.clone()),
        }
        hidden
    }
}
