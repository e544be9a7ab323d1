// BERT WordPiece tokenizer (uncased), reproducing the transformers BertTokenizer that the
// MiniLM text encoder was trained with, id for id.
//
//   text --special tokens--> segments --basic tokenizer--> words --WordPiece--> token ids
//
// Special tokens ([CLS], [SEP], [PAD], [MASK], [UNK]) written literally in the prompt are
// matched first, case-sensitively, and become single tokens, as in the reference. The basic
// tokenizer cleans the text (drops controls, maps whitespace to spaces), puts each CJK
// ideograph in a word of its own, strips accents (NFD, drop non-spacing marks), lower-cases,
// splits on whitespace and isolates punctuation. WordPiece then splits each word greedily into
// the longest vocabulary pieces, later pieces with the "##" prefix; a word longer than
// 100 code points, or one that cannot be covered, becomes a single [UNK].
//
// Word spans are what editing works with: "a person waves the right hand." has the words
// a | person | waves | the | right | hand | . and each word knows its token positions and its
// place in the prompt, so an edit can name a word and reach all of its word pieces.
#pragma once
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include "motionclr/safetensors.h"
#include "text/unicode.h"

namespace motionclr::text {

struct WordSpan {
  std::string text;    // the word as written in the prompt (a slice of the input)
  int char_begin = 0;  // [char_begin, char_end): code point indices into the prompt,
  int char_end = 0;    //   the same numbers as Python str indices
  int byte_begin = 0;  // [byte_begin, byte_end): UTF-8 byte offsets into the prompt
  int byte_end = 0;
  int token_begin = 0;  // [token_begin, token_end): positions in Encoding::ids
  int token_end = 0;
};

struct Encoding {
  std::vector<int32_t> ids;
  std::vector<std::string> tokens;  // tokens[i] is the vocabulary string of ids[i]
  std::vector<WordSpan> words;      // in prompt order; only words with at least one token kept
  int length = 0;                   // real tokens (special tokens included), padding excluded
  bool truncated = false;           // word pieces were dropped to fit the token budget
  // 1 for the real tokens, 0 for the padding; ids.size() entries.
  std::vector<uint8_t> attention_mask() const;
};

class WordPieceTokenizer {
 public:
  static constexpr int kMaxCharsPerWord = 100;
  static constexpr const char* kContinuation = "##";

  // vocab[i] is the token of id i. The special tokens [PAD] [UNK] [CLS] [SEP] must be present
  // ([MASK] is optional). Throws motionclr::Error otherwise.
  explicit WordPieceTokenizer(std::vector<std::string> vocab);
  // One token per line (a trailing newline and "\r\n" line ends are accepted).
  static WordPieceTokenizer from_vocab_text(const std::string& text);
  // The "vocab" metadata entry written by training/convert_minilm.py; checks the "tokenizer"
  // entry, when present, for settings this implementation does not support (cased vocab).
  static WordPieceTokenizer from_safetensors(const SafeTensors& st);

  // Word pieces of the prompt with no special tokens added and no length limit; token
  // positions in the spans count from 0.
  Encoding tokenize(const std::string& text) const;
  // [CLS] pieces [SEP] [PAD]...: exactly max_tokens ids (max_tokens >= 2). Pieces beyond
  // max_tokens - 2 are dropped (truncated = true); a word cut in two keeps its first pieces.
  Encoding encode(const std::string& text, int max_tokens = 32) const;

  int32_t id(const std::string& token) const;  // -1 when the token is not in the vocabulary
  const std::string& token(int32_t id) const;  // throws for an id outside the vocabulary
  int32_t vocab_size() const { return static_cast<int32_t>(vocab_.size()); }
  int32_t pad_id() const { return pad_id_; }
  int32_t unk_id() const { return unk_id_; }
  int32_t cls_id() const { return cls_id_; }
  int32_t sep_id() const { return sep_id_; }

 private:
  struct Word;  // a basic-tokenizer word before WordPiece
  void basic_tokenize(const std::string& text, const std::vector<CodePoint>& cps,
                      std::vector<Word>& words) const;
  void word_pieces(const std::string& word, int n_chars, std::vector<int32_t>& out) const;

  std::vector<std::string> vocab_;
  std::unordered_map<std::string, int32_t> ids_;
  std::vector<std::pair<std::string, int32_t>> specials_;  // matched literally in the text
  int32_t pad_id_ = -1, unk_id_ = -1, cls_id_ = -1, sep_id_ = -1;
};

}  // namespace motionclr::text
