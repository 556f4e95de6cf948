//! What a tape is for, and the one table of which fused op runs in which mode.

/// What a tape is for. The mode alone decides which fused ops run (`Fused::modes`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Recording for backward; batch norm's statistics are this batch's.
    Train,
    /// Recording, batch norm's statistics every rank's (`Tape::sync_batchnorm`).
    TrainSynced,
    /// Recording, every layer's output kept under its name (`ria summary`'s tags).
    TrainTraced,
    /// Nothing recorded or kept: values may be overwritten once read.
    Inference,
    /// Nothing recorded, every named value kept (`ria trace`, the precision check).
    Traced,
    /// Nothing recorded; every ReLU, ReLU6 and max-pool takes the piece a recorded
    /// forward took (`Tape::frozen`, ops/frozen.rs): `ria gradcheck --weights`.
    Frozen,
}

impl Mode {
    pub const ALL: [Mode; 6] =
        [Mode::Train, Mode::TrainSynced, Mode::TrainTraced, Mode::Inference, Mode::Traced, Mode::Frozen];
}

/// The fused ops, each with the modes it serves: the one place that decides whether
/// a layer runs one fused op or the plain ops it stands for. The encoder's fusions give
/// the plain ops' bits (tests/it/models.rs), so for them the choice changes speed and
/// memory only; the decoder's two give the plain path's values up to the order of
/// summation (tests/it/decode.rs, tests/it/tape.rs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fused {
    /// A convolution, the inference batch norm after it, its ReLU/ReLU6 and a block's
    /// residual sum (and ReLU) as one op (`Tape::conv2d_bn_eval`): each part of the
    /// output gets the rest while in cache, and the values between are never seen.
    ConvBatchNormEval,
    /// Training batch norm and its ReLU/ReLU6 as one op (`Tape::batchnorm2d_act`). Not
    /// synchronized (that op is dist's) and not traced (its output would not be named).
    BatchNormTrainAct,
    /// An op that writes over an input nothing reads again (`activation_consuming`,
    /// `add_relu_consuming`); `take_for_overwrite` also checks that no backward reads it.
    Overwrite,
    /// Winograd's filter transforms made once and kept in the store (`ops/conv.rs`):
    /// only where the weights cannot move.
    ReusedFilters,
    /// A residual sum and its ReLU as one op (`Tape::add_relu_consuming`).
    AddRelu,
    /// The decoder's teacher-forced steps as one op (`Tape::decoder_teacher_forcing`,
    /// kernels/src/decoder/); the plain path is `Decoder::teacher_forcing_reference`.
    DecoderAsOneOp,
    /// Decoding reads the LSTM's, the gate's and the output layer's weights as
    /// transposed copies, from two rows on (`Decoder::decoding_weights`).
    TransposedWeights,
}

impl Fused {
    pub const ALL: [Fused; 7] = [
        Fused::ConvBatchNormEval,
        Fused::BatchNormTrainAct,
        Fused::Overwrite,
        Fused::ReusedFilters,
        Fused::AddRelu,
        Fused::DecoderAsOneOp,
        Fused::TransposedWeights,
    ];

    /// The modes this fused op serves.
    pub fn modes(self) -> &'static [Mode] {
        match self {
            Fused::ConvBatchNormEval => &[Mode::Inference],
            Fused::BatchNormTrainAct => &[Mode::Train, Mode::Inference],
            Fused::Overwrite => &[Mode::Train, Mode::TrainSynced, Mode::Inference],
            Fused::ReusedFilters => &[Mode::Inference, Mode::Traced, Mode::Frozen],
            Fused::AddRelu => &[Mode::Train, Mode::TrainSynced, Mode::TrainTraced, Mode::Inference, Mode::Traced],
            // Frozen too: gradcheck's differences must run the training forward's ops.
            Fused::DecoderAsOneOp => &Mode::ALL,
            // Decoding runs on inference tapes only.
            Fused::TransposedWeights => &[Mode::Inference, Mode::Traced],
        }
    }
}
