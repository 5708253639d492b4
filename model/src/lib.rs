//! π0 in Burn: the SigLIP vision tower, PaliGemma's Gemma-2B and the Gemma-300M action expert
//! sharing each layer's attention, flow matching, and loading of the public checkpoints.
//!
//! The model is backend-generic: tensors carry no backend type in Burn 0.22, and the `Device`
//! given to [`Pi0Config::init`] picks CPU (`flex`, `ndarray`) or GPU (`wgpu`, `cuda`) at run time.
//!
//! Reading order: [`config`] → [`siglip`], [`gemma`] (with [`norm`], [`rope`], [`mask`]) →
//! [`pi0`] (the algorithm) → [`checkpoint`] (key layouts) → [`parity`] (reference check).

pub mod activation;
pub mod attention;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod error;
pub mod gemma;
pub mod hooks;
pub mod mask;
pub mod norm;
pub mod observation;
pub mod params;
pub mod parity;
pub mod pi0;
pub mod precision;
pub mod preprocess;
pub mod rope;
pub mod siglip;
pub mod tensor_io;
pub mod timestep;
pub mod tokenizer;

pub use checkpoint::{
    CheckpointLayout, load_checkpoint, load_pretrained, save_checkpoint, save_pretrained,
};
pub use config::{GemmaConfig, Pi0Config, SiglipConfig};
pub use error::ModelError;
pub use hooks::{LayerHook, RecordHook, Stream};
pub use observation::Observation;
pub use pi0::{Pi0, SampleOutput, TrainOutput};
pub use tokenizer::PromptTokenizer;
