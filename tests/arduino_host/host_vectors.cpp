// host_vectors.cpp -- checks the sketch's frame code (mq_frame.cpp) on the host.
//
//   host_vectors VECTORS.json   check every vector of tests/vectors/arduino_frames.json plus
//                               the unit conversions; print "checked N vectors"; exit 0 if all pass
//   host_vectors watchdog T0    motor watchdog trace: read "<elapsed_us> <a|d|t>" lines on stdin
//                               (a = armed command at half throttle, d = disarmed command, t = tick),
//                               run at micros() = T0 + elapsed (mod 2^32), print
//                               "<elapsed_us> <esc1..4 us> <tripped>" per line
//
// Built by tests/test_arduino_link.py with g++ -std=c++17 -Wall -Wextra -Werror.
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "mq_frame.h"

namespace {

// ---- a small JSON reader: objects, arrays, strings without escapes, integers ------------
struct Json {
  enum Kind { kNum, kStr, kArr, kObj } kind = kNum;
  long long num = 0;
  std::string str;
  std::vector<Json> items;
  std::vector<std::pair<std::string, Json>> fields;

  const Json& operator[](const std::string& key) const {
    for (const auto& f : fields)
      if (f.first == key) return f.second;
    std::fprintf(stderr, "missing key %s\n", key.c_str());
    std::exit(2);
  }
};

class Reader {
 public:
  explicit Reader(const std::string& text) : s_(text) {}
  Json value() {
    skip();
    Json j;
    char c = peek();
    if (c == '{') {
      j.kind = Json::kObj;
      ++i_;
      while (!close('}')) {
        Json key = value();
        expect(':');
        j.fields.emplace_back(key.str, value());
      }
    } else if (c == '[') {
      j.kind = Json::kArr;
      ++i_;
      while (!close(']')) j.items.push_back(value());
    } else if (c == '"') {
      j.kind = Json::kStr;
      size_t end = s_.find('"', ++i_);
      if (end == std::string::npos || s_.find('\\', i_) < end) fail("unsupported string");
      j.str = s_.substr(i_, end - i_);
      i_ = end + 1;
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      size_t used = 0;
      j.num = std::stoll(s_.substr(i_, 24), &used);
      i_ += used;
    } else {
      fail("unexpected character");
    }
    return j;
  }

 private:
  void skip() {
    while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_;
  }
  char peek() { return i_ < s_.size() ? s_[i_] : '\0'; }
  void expect(char c) {
    skip();
    if (peek() != c) fail("expected punctuation");
    ++i_;
  }
  bool close(char c) {  // true at the closing bracket; eats a separating comma
    skip();
    if (peek() == c) return ++i_, true;
    if (peek() == ',') ++i_;
    return false;
  }
  [[noreturn]] void fail(const char* what) {
    std::fprintf(stderr, "JSON: %s at offset %zu\n", what, i_);
    std::exit(2);
  }
  const std::string& s_;
  size_t i_ = 0;
};

std::vector<uint8_t> unhex(const std::string& h) {
  std::vector<uint8_t> out;
  for (size_t i = 0; i + 1 < h.size(); i += 2) out.push_back(static_cast<uint8_t>(std::stoul(h.substr(i, 2), nullptr, 16)));
  return out;
}

std::string hex(const uint8_t* p, size_t n) {
  std::string s;
  char b[3];
  for (size_t i = 0; i < n; ++i) std::snprintf(b, sizeof b, "%02x", p[i]), s += b;
  return s;
}

int failures = 0;
void check(bool ok, const std::string& name, const std::string& what) {
  if (!ok) std::fprintf(stderr, "FAIL %s: %s\n", name.c_str(), what.c_str()), ++failures;
}

// ---- vector sections --------------------------------------------------------------------
size_t encode_uplink(const Json& v, uint8_t* out) {
  std::vector<long long> f;
  for (const auto& x : v["fields"].items) f.push_back(x.num);
  const auto seq = static_cast<uint8_t>(v["seq"].num);
  auto i16 = [&](size_t i) { return static_cast<int16_t>(f.at(i)); };
  auto u16 = [&](size_t i) { return static_cast<uint16_t>(f.at(i)); };
  switch (v["id"].num) {
    case mq::kIdImuSample: {
      mq::ImuSample m{static_cast<uint32_t>(f.at(0)), {i16(1), i16(2), i16(3)}, {i16(4), i16(5), i16(6)}};
      return mq::encode(m, seq, out);
    }
    case mq::kIdBattery: return mq::encode(mq::Battery{u16(0), i16(1)}, seq, out);
    case mq::kIdStatus: {
      mq::Status m{(f.at(0) & 1) != 0, (f.at(0) & 2) != 0, u16(1), u16(2), u16(3), u16(4), i16(5)};
      return mq::encode(m, seq, out);
    }
    case mq::kIdError: return mq::encode(mq::Error{static_cast<uint8_t>(f.at(0)), u16(1)}, seq, out);
    case mq::kIdPong: return mq::encode(mq::Pong{u16(0), static_cast<uint32_t>(f.at(1))}, seq, out);
  }
  return 0;
}

void on_message(const mq::Downlink& m, void* ctx) {
  auto* got = static_cast<std::vector<std::vector<long long>>*>(ctx);
  if (m.id == mq::kIdActuatorCommand) {
    const auto& a = m.actuator;
    got->push_back({m.id, a.throttle[0], a.throttle[1], a.throttle[2], a.throttle[3], a.fold_cdeg, a.armed ? 1 : 0});
  } else {
    got->push_back({m.id, m.ping.nonce});
  }
}

void check_decode(const Json& v) {
  const std::string& name = v["name"].str;
  mq::Decoder d;
  std::vector<std::vector<long long>> got, want;
  for (uint8_t b : unhex(v["stream"].str)) d.push(b, on_message, &got);
  for (const auto& m : v["messages"].items) {
    want.emplace_back();
    for (const auto& x : m.items) want.back().push_back(x.num);
  }
  check(got == want, name, "decoded messages differ");
  const mq::Stats& s = d.stats();
  const std::pair<const char*, uint32_t> counters[] = {
      {"frames_ok", s.frames_ok},   {"bad_crc", s.bad_crc},       {"truncated", s.truncated},
      {"malformed", s.malformed},   {"unknown_id", s.unknown_id}, {"seq_gaps", s.seq_gaps},
      {"garbage_bytes", s.garbage_bytes}};
  for (const auto& c : counters)
    check(v["stats"][c.first].num == c.second, name, std::string(c.first) + " = " + std::to_string(c.second));
}

// ---- unit conversions (not in the JSON: the Python side has no MPU or pulse code) --------
void check_conversions() {
  const double accel = 9.80665 / 2048 * 200, gyro = M_PI / 180 / 16.4 * 800;
  for (long r = -32768; r <= 32767; ++r) {
    const auto raw = static_cast<int16_t>(r);
    check(std::fabs(mq::accel_counts_from_mpu16g(raw) - raw * accel) <= 0.8, "accel", std::to_string(r));
    check(std::fabs(mq::gyro_counts_from_mpu2000dps(raw) - raw * gyro) <= 0.6, "gyro", std::to_string(r));
  }
  mq::ActuatorCommand c{{0, 5000, 10000, 12345}, 0, true};
  uint16_t us[4];
  mq::esc_pulses_us(c, false, us);
  check(us[0] == 1000 && us[1] == 1500 && us[2] == 2000 && us[3] == 2000, "esc", "armed mapping");
  mq::esc_pulses_us(c, true, us);
  check(us[1] == 1000 && us[2] == 1000, "esc", "tripped forces minimum");
  c.armed = false;
  mq::esc_pulses_us(c, false, us);
  check(us[1] == 1000 && us[2] == 1000, "esc", "disarmed forces minimum");
  const mq::ServoCal cal{0, 5000, 1000, 1556};
  check(mq::servo_pulse_us(0, cal) == 1000 && mq::servo_pulse_us(5000, cal) == 1556, "servo", "ends");
  check(mq::servo_pulse_us(2500, cal) == 1278 && mq::servo_pulse_us(9000, cal) == 1556, "servo", "middle, clamp");
  check(mq::servo_pulse_us(-300, cal) == 1000, "servo", "clamp low");
}

int run_vectors(const char* path) {
  std::ifstream in(path);
  if (!in) return std::fprintf(stderr, "cannot read %s\n", path), 2;
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string text = ss.str();
  const Json root = Reader(text).value();
  long long n = 0;
  for (const auto& v : root["crc"].items) {
    const auto data = unhex(v["data"].str);
    check(mq::crc16(data.data(), data.size()) == v["crc"].num, v["name"].str, "crc");
    ++n;
  }
  for (const auto& v : root["encode"].items) {
    uint8_t out[mq::kMaxFrame];
    const size_t len = encode_uplink(v, out);
    check(hex(out, len) == v["frame"].str, v["name"].str, "frame " + hex(out, len));
    ++n;
  }
  for (const auto& v : root["decode"].items) check_decode(v), ++n;
  check(n == root["count"].num, "count", "vector count differs from \"count\"");
  check(root["protocol_version"].num == mq::kProtocolVersion, "protocol_version", "differs");
  check_conversions();
  std::printf("checked %lld vectors\nwatchdog_timeout_us %lu\n", n, static_cast<unsigned long>(mq::kWatchdogTimeoutUs));
  return failures == 0 ? 0 : 1;
}

int run_watchdog(unsigned long long t0) {
  mq::Watchdog wd;
  mq::ActuatorCommand cmd{{0, 0, 0, 0}, 0, false};
  unsigned long long elapsed;
  char event;
  while (std::scanf("%llu %c", &elapsed, &event) == 2) {
    const auto now = static_cast<uint32_t>(t0 + elapsed);
    if (event == 'a' || event == 'd') {
      cmd = mq::ActuatorCommand{{5000, 5000, 5000, 5000}, 2500, event == 'a'};
      wd.feed(now);
    }
    const bool tripped = wd.tripped(now);
    uint16_t us[4];
    mq::esc_pulses_us(cmd, tripped, us);
    std::printf("%llu %u %u %u %u %d\n", elapsed, us[0], us[1], us[2], us[3], tripped ? 1 : 0);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc == 3 && std::string(argv[1]) == "watchdog") return run_watchdog(std::strtoull(argv[2], nullptr, 10));
  if (argc == 2) return run_vectors(argv[1]);
  std::fprintf(stderr, "usage: %s VECTORS.json | %s watchdog T0_US\n", argv[0], argv[0]);
  return 2;
}
