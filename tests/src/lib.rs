//! Test doubles and helpers for whole-system tests. Nothing here is a feature: the scripted server below
//! stands in for a real language-model server so runs are fast and their content predictable.

pub mod experiments;
pub mod llama_server;
pub mod party;
pub mod procs;
pub mod questionnaire;
pub mod scripted_llm;
pub mod trace;
