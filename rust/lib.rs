//! bbhec
