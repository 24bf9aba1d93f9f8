//! The order of a block's adaLN modulation chunks (spec §2.4, §3.6), defined once for the
//! burn blocks, their loader and the compiled host model.
//!
//! `adaLN_modulation.1` maps `SiLU(c)` to `k·D` values, split into `k` chunks of `D`: shift,
//! scale and gate for self-attention, for the text cross-attention, for the scene
//! cross-attention (scene blocks only) and for the feed-forward — `k` = 9, or 12 in a scene
//! block. The feed-forward's chunks are the last three either way.

/// One chunk of a block's modulation row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Chunk {
    SelfShift,
    SelfScale,
    SelfGate,
    TextShift,
    TextScale,
    TextGate,
    SceneShift,
    SceneScale,
    SceneGate,
    FfnShift,
    FfnScale,
    FfnGate,
}

impl Chunk {
    /// The number of chunks of a block: 9, or 12 with scene cross-attention.
    pub(crate) const fn count(scene: bool) -> usize {
        if scene { 12 } else { 9 }
    }

    /// This chunk's position in the modulation row of a block with (`scene`) or without
    /// scene cross-attention. A scene chunk of a block without scene attention has none.
    pub(crate) fn index(self, scene: bool) -> Option<usize> {
        let i = self as usize;
        match (scene, self) {
            (true, _) => Some(i),
            (false, Chunk::SceneShift | Chunk::SceneScale | Chunk::SceneGate) => None,
            (false, _) if i >= Chunk::FfnShift as usize => Some(i - 3),
            (false, _) => Some(i),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Chunk;

    #[test]
    fn base_blocks_have_nine_chunks_and_scene_blocks_twelve_with_the_ffn_last() {
        let all = [
            Chunk::SelfShift,
            Chunk::SelfScale,
            Chunk::SelfGate,
            Chunk::TextShift,
            Chunk::TextScale,
            Chunk::TextGate,
            Chunk::SceneShift,
            Chunk::SceneScale,
            Chunk::SceneGate,
            Chunk::FfnShift,
            Chunk::FfnScale,
            Chunk::FfnGate,
        ];
        for scene in [false, true] {
            let mut seen: Vec<usize> = all.iter().filter_map(|c| c.index(scene)).collect();
            assert_eq!(seen.len(), Chunk::count(scene));
            assert_eq!(Chunk::FfnGate.index(scene), Some(Chunk::count(scene) - 1));
            seen.sort_unstable();
            assert_eq!(seen, (0..Chunk::count(scene)).collect::<Vec<_>>());
        }
        assert_eq!(Chunk::TextGate.index(false), Some(5));
        assert_eq!(Chunk::SceneShift.index(true), Some(6));
        assert_eq!(Chunk::FfnShift.index(false), Some(6));
        assert_eq!(Chunk::SceneGate.index(false), None);
    }
}
