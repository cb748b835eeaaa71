// MCAP files (https://mcap.dev/spec, format version 0), read here from the published format:
// Debian has no MCAP library. Records are { u8 opcode, u64 content length, content }; strings
// and byte arrays carry a u32 length, maps and arrays a u32 byte length. Chunks hold records
// (Schema, Channel, Message) uncompressed, zstd- or lz4-compressed (libzstd, liblz4's frame
// format). Open uses the summary section (Schema, Channel and Chunk Index records) and the
// Message Index records after each chunk, so only the index is read; without a summary (or
// chunk indexes) it walks every record. Every length and offset read from the file is checked
// against the bytes it may span before it is used or allocated.
#include <algorithm>
#include <cstring>
#include <fstream>
#include <functional>
#include <set>

#include <lz4frame.h>
#include <zstd.h>

#include "bag_common.hpp"
#include "changedet/core/check.hpp"
#include "changedet/core/map_file.hpp"
#include "ros2_storage.hpp"

namespace changedet::ros2 {
namespace {

constexpr std::uint8_t kMagic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};
enum Op : std::uint8_t {
  kHeader = 0x01, kFooter = 0x02, kSchema = 0x03, kChannel = 0x04, kMessage = 0x05, kChunk = 0x06,
  kMessageIndex = 0x07, kChunkIndex = 0x08, kDataEnd = 0x0F
};
constexpr std::uint64_t kRecordHead = 9;                     // opcode + length
constexpr std::uint64_t kMessageHead = 2 + 4 + 8 + 8;        // channel, sequence, log and publish time
constexpr std::uint64_t kMaxChunkBytes = std::uint64_t(1) << 30;  // uncompressed, as for ROS 1 chunks
constexpr std::uint64_t kMaxSmallRecord = std::uint64_t(1) << 26;  // a schema, channel or index record

std::uint64_t le(const std::uint8_t* p, int bytes) {
  std::uint64_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

// The fields of one record's content, each read checked against the content's end.
class Fields {
 public:
  Fields(const std::uint8_t* p, std::size_t n, std::string what) : p_(p), n_(n), what_(std::move(what)) {}
  std::uint64_t u(int bytes, const char* field) {
    need(bytes, field);
    const std::uint64_t v = le(p_ + pos_, bytes);
    pos_ += bytes;
    return v;
  }
  std::uint16_t u16(const char* f) { return static_cast<std::uint16_t>(u(2, f)); }
  std::uint32_t u32(const char* f) { return static_cast<std::uint32_t>(u(4, f)); }
  std::uint64_t u64(const char* f) { return u(8, f); }
  std::string string(const char* field) {
    const std::uint32_t n = u32(field);
    need(n, field);
    std::string s(reinterpret_cast<const char*>(p_ + pos_), n);
    pos_ += n;
    return s;
  }
  // A u32-byte-length prefixed part (a map, an array, bytes): its start and length.
  std::pair<const std::uint8_t*, std::size_t> block(const char* field) {
    const std::uint32_t n = u32(field);
    need(n, field);
    const std::uint8_t* at = p_ + pos_;
    pos_ += n;
    return {at, n};
  }
  std::size_t remaining() const { return n_ - pos_; }
  const std::string& what() const { return what_; }

 private:
  void need(std::uint64_t bytes, const char* field) const {
    CHANGEDET_IO_CHECK(bytes <= n_ - pos_, what_ << ": damaged MCAP (" << field << " needs " << bytes << " bytes, "
                                                 << n_ - pos_ << " are left in the record)");
  }
  const std::uint8_t* p_;
  std::size_t n_, pos_ = 0;
  std::string what_;
};

struct Chunk {
  std::uint64_t pos = 0;          // of its record in the file
  std::uint64_t records_pos = 0;  // of its records in the file
  std::uint64_t records_size = 0;  // bytes in the file
  std::uint64_t uncompressed_size = 0;
  std::uint32_t crc = 0;
  std::string compression;
};

struct ChannelInfo {
  std::string topic, encoding;
  std::uint16_t schema = 0;
};

// Decompresses a zstd or lz4 (frame format) chunk into exactly `size` bytes; the output grows
// as data comes out, so a chunk declaring more than it holds allocates only what it holds.
std::vector<std::uint8_t> decompress(const Chunk& c, const std::vector<std::uint8_t>& in, const std::string& what) {
  std::vector<std::uint8_t> out;
  std::size_t produced = 0, consumed = 0;
  const std::size_t cap = static_cast<std::size_t>(c.uncompressed_size) + 1;  // one more: to see excess
  // step(dst, dst_size, src, src_size) -> {bytes written, bytes read, finished, error text}
  struct Step {
    std::size_t wrote, read;
    bool frame_done;
    const char* error;
  };
  std::function<Step(std::uint8_t*, std::size_t, const std::uint8_t*, std::size_t)> step;
  std::unique_ptr<ZSTD_DStream, decltype(&ZSTD_freeDStream)> zs(nullptr, ZSTD_freeDStream);
  LZ4F_dctx* lz = nullptr;
  struct FreeLz {
    LZ4F_dctx*& c;
    ~FreeLz() {
      if (c) LZ4F_freeDecompressionContext(c);
    }
  } free_lz{lz};
  if (c.compression == "zstd") {
    zs.reset(ZSTD_createDStream());
    CHANGEDET_IO_CHECK(zs && !ZSTD_isError(ZSTD_initDStream(zs.get())), what << ": cannot start zstd");
    step = [&](std::uint8_t* d, std::size_t dn, const std::uint8_t* s, std::size_t sn) {
      ZSTD_outBuffer ob{d, dn, 0};
      ZSTD_inBuffer ib{s, sn, 0};
      const std::size_t r = ZSTD_decompressStream(zs.get(), &ob, &ib);
      if (ZSTD_isError(r)) return Step{0, 0, false, ZSTD_getErrorName(r)};
      return Step{ob.pos, ib.pos, r == 0, nullptr};
    };
  } else {
    CHANGEDET_IO_CHECK(!LZ4F_isError(LZ4F_createDecompressionContext(&lz, LZ4F_VERSION)), what << ": cannot start lz4");
    step = [&](std::uint8_t* d, std::size_t dn, const std::uint8_t* s, std::size_t sn) {
      std::size_t wrote = dn, read = sn;
      const std::size_t r = LZ4F_decompress(lz, d, &wrote, s, &read, nullptr);
      if (LZ4F_isError(r)) return Step{0, 0, false, LZ4F_getErrorName(r)};
      return Step{wrote, read, r == 0, nullptr};
    };
  }
  bool done = false;
  while (true) {
    if (produced == out.size()) {
      if (out.size() == cap) break;
      out.resize(std::min<std::size_t>(cap, std::max<std::size_t>(out.size() * 2, std::size_t(1) << 16)));
    }
    const Step s = step(out.data() + produced, out.size() - produced, in.data() + consumed, in.size() - consumed);
    CHANGEDET_IO_CHECK(!s.error, what << ": damaged " << c.compression << " data (" << s.error << ")");
    produced += s.wrote;
    consumed += s.read;
    done = s.frame_done && consumed == in.size();
    if (done) break;
    // Neither progress nor room to blame: the compressed data ends inside a frame.
    CHANGEDET_IO_CHECK(s.wrote != 0 || s.read != 0 || produced == out.size(),
                       what << ": truncated " << c.compression << " data");
  }
  CHANGEDET_IO_CHECK(done && produced == c.uncompressed_size,
                     what << ": the " << c.compression << " data decompresses to "
                          << (produced >= cap ? "more than " : "") << produced << " bytes, the chunk declares "
                          << c.uncompressed_size);
  out.resize(produced);
  return out;
}

class McapStorage : public Storage {
 public:
  explicit McapStorage(const std::string& file) : file_(file), f_(file, "MCAP"), size_(f_.size()) {
    std::uint8_t magic[8] = {};
    CHANGEDET_IO_CHECK(size_ >= 8, file << ": not an MCAP file (" << size_ << " bytes, no magic)");
    read(0, magic, 8, "the magic");
    CHANGEDET_IO_CHECK(std::memcmp(magic, kMagic, 5) == 0, file << ": not an MCAP file (no \\x89MCAP magic)");
    CHANGEDET_IO_CHECK(magic[5] == '0' && magic[6] == '\r' && magic[7] == '\n',
                       file << ": unsupported MCAP version '" << char(magic[5]) << "' (0 only)");
    if (!read_summary()) linear_scan();
    std::sort(refs_.begin(), refs_.end(), [](const Ref& a, const Ref& b) { return a.order < b.order; });
  }

  const std::string& file() const override { return file_; }

  std::map<std::string, TopicInfo> topics() const override {
    std::map<std::string, TopicInfo> out;
    for (const auto& [id, ch] : channels_) {
      TopicInfo& t = out[ch.topic];
      const std::string type = type_of(ch);
      CHANGEDET_IO_CHECK(t.encoding.empty() || (t.type == type && t.encoding == ch.encoding),
                         file_ << ": topic " << ch.topic << " has channels of two types or encodings, " << t.type
                               << " (" << t.encoding << ") and " << type << " (" << ch.encoding << ")");
      t.type = type;
      t.encoding = ch.encoding;
      const auto n = counts_.find(id);
      if (n != counts_.end()) t.messages += n->second;
    }
    return out;
  }

  std::vector<MessageRef> messages(const std::string& topic) const override {
    std::vector<MessageRef> out;
    for (const Ref& r : refs_)
      if (channels_.at(r.ref.channel).topic == topic) out.push_back(r.ref);
    return out;
  }

  void read(const MessageRef& m, std::vector<std::uint8_t>& out) override {
    const std::string what = file_ + ": message record at byte " + std::to_string(m.where) +
                             (m.chunk ? " of chunk " + std::to_string(m.chunk - 1) : std::string());
    CHANGEDET_IO_CHECK(m.chunk <= chunks_.size(), what << ": no such chunk");
    std::uint8_t head[kRecordHead + kMessageHead];
    const auto get = [&](std::uint64_t at, void* dst, std::uint64_t n) {
      if (m.chunk == 0) return read(at, dst, n, "a message");
      const Chunk& c = chunks_[m.chunk - 1];
      const std::uint64_t size = c.compression.empty() ? c.records_size : c.uncompressed_size;
      CHANGEDET_IO_CHECK(at <= size && n <= size - at, what << ": damaged MCAP (the message runs past its chunk)");
      if (c.compression.empty()) return read(c.records_pos + at, dst, n, "a message");
      const std::vector<std::uint8_t>& data = chunk_data(m.chunk - 1);
      std::memcpy(dst, data.data() + at, n);
    };
    get(m.where, head, sizeof head);
    const std::uint64_t len = le(head + 1, 8);
    CHANGEDET_IO_CHECK(head[0] == kMessage && len >= kMessageHead && le(head + kRecordHead, 2) == m.channel,
                       what << ": damaged MCAP (not a message record of channel " << m.channel << ")");
    // Checked against the region before the buffer is sized.
    const std::uint64_t region = m.chunk == 0 ? size_
                                 : chunks_[m.chunk - 1].compression.empty() ? chunks_[m.chunk - 1].records_size
                                                                           : chunks_[m.chunk - 1].uncompressed_size;
    CHANGEDET_IO_CHECK(len <= region - m.where - kRecordHead,
                       what << ": damaged MCAP (a message of " << len << " bytes runs past its "
                            << (m.chunk ? "chunk" : "file") << ")");
    out.resize(static_cast<std::size_t>(len - kMessageHead));
    get(m.where + sizeof head, out.data(), out.size());
  }

 private:
  struct Ref {
    MessageRef ref;
    std::uint64_t order = 0;  // file order: (chunk, offset) or the scan's count
  };

  void read(std::uint64_t pos, void* out, std::uint64_t n, const char* what) { f_.read(pos, out, n, what); }

  std::string type_of(const ChannelInfo& ch) const {
    const auto s = schemas_.find(ch.schema);
    return s == schemas_.end() ? std::string() : s->second;
  }

  // Reads the record at `pos` of a region ending at `end` through `get`: its opcode and length.
  template <typename Get>
  static std::pair<std::uint8_t, std::uint64_t> record_head(Get&& get, std::uint64_t pos, std::uint64_t end,
                                                            const std::string& where) {
    CHANGEDET_IO_CHECK(pos <= end && end - pos >= kRecordHead,
                       where << ": truncated MCAP (a record at byte " << pos << " has no opcode and length)");
    std::uint8_t h[kRecordHead];
    get(pos, h, kRecordHead);
    const std::uint64_t len = le(h + 1, 8);
    CHANGEDET_IO_CHECK(len <= end - pos - kRecordHead, where << ": truncated MCAP (the record at byte " << pos
                                                             << " (opcode " << int(h[0]) << ") declares " << len
                                                             << " bytes, " << end - pos - kRecordHead << " are left)");
    return {h[0], len};
  }

  template <typename Get>
  std::vector<std::uint8_t> content(Get&& get, std::uint64_t pos, std::uint64_t len, const std::string& where) {
    CHANGEDET_IO_CHECK(len <= kMaxSmallRecord, where << ": damaged MCAP (a " << len << "-byte record at byte " << pos << ")");
    std::vector<std::uint8_t> c(static_cast<std::size_t>(len));
    get(pos + kRecordHead, c.data(), len);
    return c;
  }

  void add_schema(const std::vector<std::uint8_t>& c, const std::string& where) {
    Fields f(c.data(), c.size(), where + " (schema)");
    const std::uint16_t id = f.u16("id");
    const std::string name = f.string("name");
    CHANGEDET_IO_CHECK(id != 0, f.what() << ": damaged MCAP (schema id 0 is reserved)");
    const auto it = schemas_.find(id);
    CHANGEDET_IO_CHECK(it == schemas_.end() || it->second == name,
                       f.what() << ": damaged MCAP (schema " << id << " is both " << it->second << " and " << name << ")");
    schemas_[id] = name;
  }

  void add_channel(const std::vector<std::uint8_t>& c, const std::string& where) {
    Fields f(c.data(), c.size(), where + " (channel)");
    const std::uint16_t id = f.u16("id");
    ChannelInfo ch;
    ch.schema = f.u16("schema id");
    ch.topic = f.string("topic");
    ch.encoding = f.string("message encoding");
    f.block("metadata");
    CHANGEDET_IO_CHECK(ch.schema == 0 || schemas_.count(ch.schema),
                       f.what() << ": damaged MCAP (channel " << id << " names schema " << ch.schema
                                << ", which has no schema record before it)");
    const auto it = channels_.find(id);
    CHANGEDET_IO_CHECK(it == channels_.end() || (it->second.topic == ch.topic && it->second.schema == ch.schema),
                       f.what() << ": damaged MCAP (channel " << id << " is both " << it->second.topic << " and "
                                << ch.topic << ")");
    channels_[id] = ch;
  }

  // Indexes a message (channel, log time) if its channel is of a kind the readers use.
  void add_message(std::uint16_t channel, std::uint64_t log_time, std::uint32_t chunk, std::uint64_t where,
                   std::uint64_t order, const std::string& what) {
    const auto it = channels_.find(channel);
    CHANGEDET_IO_CHECK(it != channels_.end(), what << ": damaged MCAP (a message of channel " << channel
                                                   << ", which has no channel record before it)");
    ++counts_[channel];
    if (bag::kind_of(type_of(it->second)) == bag::Kind::Other) return;
    Ref r;
    r.ref.where = where;
    r.ref.log_time = log_time;
    r.ref.chunk = chunk;
    r.ref.channel = channel;
    r.order = order;
    refs_.push_back(r);
  }

  Chunk parse_chunk(std::uint64_t pos, std::uint64_t len) {
    const std::string where = file_ + ": chunk at byte " + std::to_string(pos);
    std::uint8_t h[8 * 3 + 4 + 4];
    CHANGEDET_IO_CHECK(len >= sizeof h, where << ": damaged MCAP (a " << len << "-byte chunk record)");
    read(pos + kRecordHead, h, sizeof h, "a chunk header");
    Chunk c;
    c.pos = pos;
    c.uncompressed_size = le(h + 16, 8);
    c.crc = static_cast<std::uint32_t>(le(h + 24, 4));
    const std::uint32_t clen = static_cast<std::uint32_t>(le(h + 28, 4));
    CHANGEDET_IO_CHECK(clen <= 64 && clen + 8 <= len - sizeof h,
                       where << ": damaged MCAP (compression name of " << clen << " bytes)");
    c.compression.resize(clen);
    read(pos + kRecordHead + sizeof h, c.compression.data(), clen, "a chunk's compression");
    std::uint8_t n[8];
    read(pos + kRecordHead + sizeof h + clen, n, 8, "a chunk's records length");
    c.records_size = le(n, 8);
    c.records_pos = pos + kRecordHead + sizeof h + clen + 8;
    CHANGEDET_IO_CHECK(c.records_size == len - sizeof h - clen - 8,
                       where << ": damaged MCAP (records of " << c.records_size << " bytes in a record of " << len << ")");
    CHANGEDET_IO_CHECK(c.compression.empty() || c.compression == "zstd" || c.compression == "lz4",
                       where << ": unsupported chunk compression '" << c.compression << "' (none, zstd, lz4)");
    CHANGEDET_IO_CHECK(c.uncompressed_size <= kMaxChunkBytes,
                       where << ": damaged MCAP (" << c.uncompressed_size << " uncompressed bytes, at most " << kMaxChunkBytes << ")");
    CHANGEDET_IO_CHECK(!c.compression.empty() || c.uncompressed_size == c.records_size,
                       where << ": damaged MCAP (an uncompressed chunk of " << c.records_size << " bytes declares "
                             << c.uncompressed_size << ")");
    return c;
  }

  // The uncompressed records of a compressed chunk (the last one is kept: sequential reads
  // decompress each chunk once).
  const std::vector<std::uint8_t>& chunk_data(std::size_t k) {
    if (cached_ == k + 1) return cache_;
    const Chunk& c = chunks_[k];
    const std::string where = file_ + ": chunk at byte " + std::to_string(c.pos);
    CHANGEDET_IO_CHECK(c.records_size <= kMaxChunkBytes, where << ": damaged MCAP (" << c.records_size << " compressed bytes)");
    std::vector<std::uint8_t> packed(static_cast<std::size_t>(c.records_size));
    read(c.records_pos, packed.data(), packed.size(), "a chunk's records");
    cached_ = 0;
    cache_ = decompress(c, packed, where);
    CHANGEDET_IO_CHECK(c.crc == 0 || crc32(cache_.data(), cache_.size()) == c.crc,
                       where << ": damaged MCAP (CRC mismatch of the uncompressed records)");
    cached_ = k + 1;
    return cache_;
  }

  // Walks the records of chunk k: schemas, channels, messages.
  void scan_chunk(std::size_t k) {
    const Chunk& c = chunks_[k];
    const std::string where = file_ + ": chunk at byte " + std::to_string(c.pos);
    const bool raw = c.compression.empty();
    const std::vector<std::uint8_t>* data = raw ? nullptr : &chunk_data(k);
    const std::uint64_t end = raw ? c.records_size : data->size();
    const auto get = [&](std::uint64_t at, void* dst, std::uint64_t n) {
      if (raw) return read(c.records_pos + at, dst, n, "a chunk record");
      std::memcpy(dst, data->data() + at, n);  // record_head / content checked at + n <= end
    };
    for (std::uint64_t pos = 0; pos < end;) {
      const auto [op, len] = record_head(get, pos, end, where);
      take_record(get, op, pos, len, static_cast<std::uint32_t>(k + 1), where + ", record at byte " + std::to_string(pos));
      pos += kRecordHead + len;
    }
  }

  // A Schema, Channel or Message record at `pos` (of the file: chunk 0, or of chunk number
  // `chunk`) is registered; others are skipped.
  template <typename Get>
  void take_record(Get&& get, std::uint8_t op, std::uint64_t pos, std::uint64_t len, std::uint32_t chunk,
                   const std::string& at) {
    if (op == kSchema || op == kChannel) {
      const std::vector<std::uint8_t> body = content(get, pos, len, at);
      op == kSchema ? add_schema(body, at) : add_channel(body, at);
    } else if (op == kMessage) {
      CHANGEDET_IO_CHECK(len >= kMessageHead, at << ": damaged MCAP (a " << len << "-byte message record)");
      std::uint8_t h[kMessageHead];
      get(pos + kRecordHead, h, kMessageHead);
      add_message(static_cast<std::uint16_t>(le(h, 2)), le(h + 6, 8), chunk, pos, next_order_++, at);
    }
  }

  // The data section record by record, from after the header to the Data End record (or the
  // last complete record of a file without a footer).
  void linear_scan() {
    const auto get = [&](std::uint64_t at, void* dst, std::uint64_t n) { read(at, dst, n, "a record"); };
    std::uint64_t pos = 8;
    bool first = true;
    while (pos < size_) {
      if (size_ - pos < kRecordHead) break;  // an unfinished file: its last record is cut
      std::uint8_t h[kRecordHead];
      get(pos, h, kRecordHead);
      const std::uint8_t op = h[0];
      const std::uint64_t len = le(h + 1, 8);
      CHANGEDET_IO_CHECK(!first || op == kHeader, file_ << ": damaged MCAP (the first record is of opcode " << int(op)
                                                        << ", not a header)");
      first = false;
      if (len > size_ - pos - kRecordHead) break;  // cut
      if (op == kDataEnd || op == kFooter) break;
      if (op == kChunk) {
        chunks_.push_back(parse_chunk(pos, len));
        scan_chunk(chunks_.size() - 1);
      } else {
        take_record(get, op, pos, len, 0, file_ + ": record at byte " + std::to_string(pos));
      }
      pos += kRecordHead + len;
    }
    CHANGEDET_IO_CHECK(!first, file_ << ": truncated MCAP (no header record)");
  }

  // The summary section, when the footer names one with chunk indexes: schemas, channels and
  // chunks from it, the messages from each chunk's message indexes (or its records when it
  // has none). False when there is no usable summary (then the file is scanned).
  bool read_summary() {
    constexpr std::uint64_t kFooterBytes = kRecordHead + 8 + 8 + 4;
    if (size_ < 8 + kFooterBytes + 8) return false;
    std::uint8_t tail[kFooterBytes + 8];
    read(size_ - sizeof tail, tail, sizeof tail, "the footer");
    if (std::memcmp(tail + kFooterBytes, kMagic, 8) != 0) return false;  // unfinished: scan
    const std::uint64_t footer = size_ - sizeof tail;
    CHANGEDET_IO_CHECK(tail[0] == kFooter && le(tail + 1, 8) == 20,
                       file_ << ": damaged MCAP (no footer record at byte " << footer << ")");
    const std::uint64_t start = le(tail + 9, 8);
    if (start == 0) return false;
    CHANGEDET_IO_CHECK(start >= 8 && start <= footer, file_ << ": damaged MCAP (the footer's summary start " << start
                                                            << " is outside the file)");
    const auto get = [&](std::uint64_t at, void* dst, std::uint64_t n) { read(at, dst, n, "a summary record"); };
    struct IndexedChunk {
      std::uint64_t start, length, index_length;
    };
    std::vector<IndexedChunk> indexed;
    for (std::uint64_t pos = start; pos < footer;) {
      const auto [op, len] = record_head(get, pos, footer, file_);
      const std::string at = file_ + ": summary record at byte " + std::to_string(pos);
      if (op == kSchema || op == kChannel) {
        take_record(get, op, pos, len, 0, at);
      } else if (op == kChunkIndex) {
        const std::vector<std::uint8_t> body = content(get, pos, len, at);
        Fields f(body.data(), body.size(), at + " (chunk index)");
        f.u64("message start time");
        f.u64("message end time");
        IndexedChunk c;
        c.start = f.u64("chunk start offset");
        c.length = f.u64("chunk length");
        f.block("message index offsets");
        c.index_length = f.u64("message index length");
        CHANGEDET_IO_CHECK(c.start >= 8 && c.start < start && c.length <= start - c.start &&
                               c.index_length <= start - c.start - c.length,
                           f.what() << ": damaged MCAP (a chunk of " << c.length << " bytes at byte " << c.start
                                    << " with " << c.index_length << " bytes of message indexes, past the data section)");
        indexed.push_back(c);
      }
      pos += kRecordHead + len;
    }
    if (indexed.empty() || channels_.empty()) return false;
    std::sort(indexed.begin(), indexed.end(), [](const IndexedChunk& a, const IndexedChunk& b) { return a.start < b.start; });
    for (const IndexedChunk& ic : indexed) {
      CHANGEDET_IO_CHECK(chunks_.empty() || ic.start >= chunks_.back().pos + 1,
                         file_ << ": damaged MCAP (two chunk indexes name the chunk at byte " << ic.start << ")");
      const auto [op, len] = record_head(get, ic.start, size_, file_);
      CHANGEDET_IO_CHECK(op == kChunk && kRecordHead + len == ic.length,
                         file_ << ": damaged MCAP (a chunk index names byte " << ic.start << ", where there is no chunk of "
                               << ic.length << " bytes)");
      chunks_.push_back(parse_chunk(ic.start, len));
      const std::uint32_t chunk = static_cast<std::uint32_t>(chunks_.size());
      if (ic.index_length == 0) {  // no message indexes: the chunk's own records
        scan_chunk(chunk - 1);
        continue;
      }
      const std::uint64_t records = chunks_.back().uncompressed_size;
      std::set<std::uint64_t> seen;  // offsets: an entry given twice is one message
      const std::uint64_t end = ic.start + ic.length + ic.index_length;
      for (std::uint64_t pos = ic.start + ic.length; pos < end;) {
        const auto [iop, ilen] = record_head(get, pos, end, file_);
        const std::string at = file_ + ": message index at byte " + std::to_string(pos);
        if (iop == kMessageIndex) {
          const std::vector<std::uint8_t> body = content(get, pos, ilen, at);
          Fields f(body.data(), body.size(), at);
          const std::uint16_t channel = f.u16("channel id");
          const auto [entries, bytes] = f.block("records");
          CHANGEDET_IO_CHECK(bytes % 16 == 0, at << ": damaged MCAP (" << bytes << " bytes of 16-byte entries)");
          for (std::size_t e = 0; e < bytes; e += 16) {
            const std::uint64_t offset = le(entries + e + 8, 8);
            CHANGEDET_IO_CHECK(offset < records, at << ": damaged MCAP (an entry at byte " << offset << " of a chunk of "
                                                    << records << " bytes)");
            if (!seen.insert(offset).second) continue;
            // Chunks are at most 2^30 bytes: (chunk, offset) in one number keeps file order.
            add_message(channel, le(entries + e, 8), chunk, offset, (std::uint64_t(chunk) << 31) + offset, at);
          }
        }
        pos += kRecordHead + ilen;
      }
    }
    return true;
  }

  std::string file_;
  bag::FileReader f_;
  std::uint64_t size_ = 0;
  std::map<std::uint16_t, std::string> schemas_;  // id -> type name
  std::map<std::uint16_t, ChannelInfo> channels_;
  std::vector<Chunk> chunks_;
  std::map<std::uint16_t, std::size_t> counts_;  // messages per channel
  std::vector<Ref> refs_;
  std::uint64_t next_order_ = 0;
  std::size_t cached_ = 0;  // chunk number + 1 of cache_
  std::vector<std::uint8_t> cache_;
};

bool starts_with(const std::string& file, const void* magic, std::size_t n) {
  std::ifstream in(file, std::ios::binary);
  std::vector<char> b(n);
  return in.read(b.data(), static_cast<std::streamsize>(n)) && std::memcmp(b.data(), magic, n) == 0;
}

}  // namespace

std::unique_ptr<Storage> open_mcap_storage(const std::string& file) { return std::make_unique<McapStorage>(file); }

bool has_mcap_magic(const std::string& file) { return starts_with(file, kMagic, 5); }
bool has_sqlite_magic(const std::string& file) { return starts_with(file, "SQLite format 3", 16); }

}  // namespace changedet::ros2
