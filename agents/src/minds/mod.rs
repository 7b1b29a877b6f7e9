//! The kinds of mind a participant can have, one module each: D2A, the NPC, the three baselines (sharing
//! [`baseline`]) and the human player.

pub mod babyagi;
pub mod baseline;
pub mod d2a;
pub mod human;
pub mod llmob;
pub mod npc;
pub mod react;
