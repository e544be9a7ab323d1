// OpenAI CLIP's byte-level BPE tokenizer (the `clip.tokenize(texts, truncate=True)` MotionCLR
// calls), id for id, with word spans for editing.
//
//   prompt --clean--> text --lower--> regex pieces --UTF-8 bytes as symbols--> BPE --> ids
//
// Cleaning follows the reference's basic_clean + whitespace_clean:
//   * ftfy.fix_text, per line, repeated until nothing changes: HTML entities ending in ';'
//     (only on lines without '<', as ftfy's "auto" mode), C1 controls read as Windows-1252,
//     Latin ligatures, full-/half-width forms, curly quotes, line breaks, ANSI terminal
//     escapes, control characters. Not reproduced: ftfy's mojibake repair (fix_encoding),
//     its all-caps entity names, and the final NFC normalisation, so decomposed accents (e
//     followed by U+0301) or mojibake such as "Ã©" tokenize differently from the reference.
//   * html.unescape twice (every HTML5 entity, numeric references, the legacy names that may
//     omit the ';'), strip, runs of whitespace -> one space, str.lower().
// The split regex is <|startoftext|>|<|endoftext|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|
// [^\s\p{L}\p{N}]+ (case-insensitive); each piece's UTF-8 bytes are mapped to printable
// symbols (GPT-2's bytes_to_unicode), "</w>" marks the last symbol, and the merges are applied
// lowest rank first.
//
// Context: SOT, the pieces' tokens, EOT, zero padding to 77 ids. Longer prompts are cut to
// 76 ids and the last one is replaced by EOT (truncate=True).
//
// Words: a word is a run of letters, digits and contractions with no space or punctuation
// inside ("person's", "90"), or a run of punctuation ("." , "..."). Its token positions count
// SOT as position 0, which is the column layout of MotionCLR's cross-attention.
#pragma once
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include "text/wordpiece.h"  // Encoding, WordSpan

namespace motionclr::text {

// The cleaned, lower-cased text with, for each code point, the range of prompt code points it
// came from (what word spans are built on).
struct CleanText {
  std::u32string text;
  std::vector<int> src_begin, src_end;  // code-point indices into the prompt
};

class ClipTokenizer {
 public:
  static constexpr int kContextLength = 77;
  static constexpr int kSotId = 49406;
  static constexpr int kEotId = 49407;
  static constexpr int kVocabSize = 49408;
  // Merges used by CLIP: lines 1 .. 48894 of bpe_simple_vocab_16e6.txt (line 0 is a header).
  static constexpr int kMerges = 49152 - 256 - 2;

  // `merges_text` is the content of bpe_simple_vocab_16e6.txt (decompressed): a "#version"
  // line, then one "left right" merge per line. Extra lines past the ones CLIP uses are
  // ignored. Throws motionclr::Error for a file with too few or malformed merges.
  explicit ClipTokenizer(const std::string& merges_text);
  // Reads the decompressed vocabulary file from disk (.txt; gzip is not read natively).
  static ClipTokenizer from_file(const std::string& path);

  // The reference's cleaning and lower-casing (exposed for tests and diagnostics).
  static CleanText clean(const std::string& prompt);
  // BPE ids of the prompt, no SOT/EOT, no length limit; spans index these ids from 0.
  Encoding tokenize(const std::string& prompt) const;
  // SOT ids EOT, zero padding, exactly context_length ids (>= 2); truncation as the reference.
  Encoding encode(const std::string& prompt, int context_length = kContextLength) const;

  const std::string& token(int32_t id) const;  // vocabulary string, e.g. "person</w>"
  int32_t id(const std::string& token) const;  // -1 when absent

 private:
  void bpe(const std::string& piece, std::vector<int32_t>& out) const;

  std::vector<std::string> vocab_;
  std::unordered_map<std::string, int32_t> ids_;
  std::unordered_map<std::string, int32_t> ranks_;  // "left right" -> merge rank
  std::string byte_symbol_[256];                    // bytes_to_unicode as UTF-8 strings
};

}  // namespace motionclr::text
