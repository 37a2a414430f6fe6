//! The label message: what every expert sends the learner.

use bytemuck::{Pod, Zeroable};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use super::{check_layout_version, IpcError, MAX_ENVS_PER_ACTOR};

/// Header of a label message.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
#[type_name("pedigree::LabelHeader")]
pub struct LabelHeader {
    /// [`IPC_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Expert index (into the job's `[[experts]]`).
    pub expert: u32,
    /// Sim actor id of the labelled batch.
    pub actor_id: u32,
    /// Its pid.
    pub pid: u32,
    /// Sequence number of the labelled batch.
    pub seq: u64,
    /// Labelled envs `K`.
    pub count: u32,
    /// Action size `A`.
    pub action_dim: u32,
}

/// A label message's sections: env index, μ_E, σ_E.
pub type LabelSections<'a> = (&'a [u32], &'a [f32], &'a [f32]);

/// A label message's sections, writable.
pub type LabelSectionsMut<'a> = (&'a mut [u32], &'a mut [f32], &'a mut [f32]);

/// Byte offsets of a label message's sections.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LabelLayout {
    /// Labelled envs `K`.
    pub count: usize,
    /// Action size `A`.
    pub action_dim: usize,
}

impl LabelLayout {
    /// Payload bytes.
    pub fn bytes(&self) -> usize {
        self.checked_bytes().expect("a label layout within usize")
    }

    /// Payload bytes, or `None` when they overflow (sizes from a header).
    pub fn checked_bytes(&self) -> Option<usize> {
        let k = self.count;
        k.checked_mul(self.action_dim)?
            .checked_mul(2)?
            .checked_add(k)?
            .checked_mul(4)
    }

    /// `checked_bytes`, or the error a receiver reports.
    fn need(&self, got: usize) -> Result<usize, IpcError> {
        let (k, a) = (self.count, self.action_dim);
        match self.checked_bytes() {
            Some(n) if got >= n => Ok(n),
            Some(n) => Err(IpcError::Size(format!(
                "label message of {got} bytes, {n} expected for {k} labels × {a} actions"
            ))),
            None => Err(IpcError::Size(format!(
                "label message of {k} labels × {a} actions overflows"
            ))),
        }
    }

    /// Splits a payload into (env index, μ_E, σ_E).
    pub fn split_mut<'a>(&self, buf: &'a mut [u8]) -> Result<LabelSectionsMut<'a>, IpcError> {
        let (k, a) = (self.count, self.action_dim);
        let need = self.need(buf.len())?;
        let words: &mut [u32] = bytemuck::try_cast_slice_mut(&mut buf[..need])
            .map_err(|e| IpcError::Size(format!("label message: {e}")))?;
        let (idx, rest) = words.split_at_mut(k);
        let (mu, sigma) = rest.split_at_mut(k * a);
        Ok((
            idx,
            bytemuck::cast_slice_mut(mu),
            bytemuck::cast_slice_mut(sigma),
        ))
    }

    /// Splits a received payload into (env index, μ_E, σ_E).
    pub fn split<'a>(&self, buf: &'a [u8]) -> Result<LabelSections<'a>, IpcError> {
        let (k, a) = (self.count, self.action_dim);
        let need = self.need(buf.len())?;
        let words: &[u32] = bytemuck::try_cast_slice(&buf[..need])
            .map_err(|e| IpcError::Size(format!("label message: {e}")))?;
        let (idx, rest) = words.split_at(k);
        let (mu, sigma) = rest.split_at(k * a);
        Ok((idx, bytemuck::cast_slice(mu), bytemuck::cast_slice(sigma)))
    }
}

/// Reads a label message for a job of `action_dim` actions: the layout
/// version, the sizes and the payload's length are checked, and every σ_E
/// must be positive and every μ_E and σ_E finite (a label the BC loss
/// could not use).
pub fn read_labels<'a>(
    h: &LabelHeader,
    payload: &'a [u8],
    action_dim: usize,
) -> Result<LabelSections<'a>, IpcError> {
    check_layout_version("label message", h.layout_version)?;
    if h.action_dim as usize != action_dim {
        return Err(IpcError::Size(format!(
            "labels of {} actions, the job's layout has {action_dim}",
            h.action_dim
        )));
    }
    let count = h.count as usize;
    if count > MAX_ENVS_PER_ACTOR {
        return Err(IpcError::Size(format!(
            "{count} labels, at most {MAX_ENVS_PER_ACTOR} per batch"
        )));
    }
    let (rows, mu, sigma) = LabelLayout { count, action_dim }.split(payload)?;
    if let Some(m) = mu.iter().find(|m| !m.is_finite()) {
        return Err(IpcError::Value(format!("a label's μ_E is {m}")));
    }
    if let Some(s) = sigma.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
        return Err(IpcError::Value(format!("a label's σ_E is {s}")));
    }
    Ok((rows, mu, sigma))
}
