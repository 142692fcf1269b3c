// The show player's core: the format reader, the sequencer, the guard and the packets.
// Layout of the show and meaning of every field: docs/export.md.
#include "sk_player.h"

#include <stdio.h>
#include <string.h>

namespace {

const uint8_t kMagic[4] = {'S', 'K', 'S', 'H'};
const uint8_t kVersion = 1;
const uint32_t kHeaderBytes = 48, kServoBytes = 10, kCueBytes = 12;
const uint8_t kRead = 0x02, kSyncWrite = 0x83;
const uint8_t kBroadcast = 0xFE;
const uint8_t kMisses = 3;  // replies missed in a row before a servo is a fault

// CRC-16 of Protocol 2.0 (poly 0x8005, init 0, no reflection), the e-manual's table.
const uint16_t kCrcTable[256] PROGMEM = {
    0x0000, 0x8005, 0x800F, 0x000A, 0x801B, 0x001E, 0x0014, 0x8011, 0x8033, 0x0036, 0x003C,
    0x8039, 0x0028, 0x802D, 0x8027, 0x0022, 0x8063, 0x0066, 0x006C, 0x8069, 0x0078, 0x807D,
    0x8077, 0x0072, 0x0050, 0x8055, 0x805F, 0x005A, 0x804B, 0x004E, 0x0044, 0x8041, 0x80C3,
    0x00C6, 0x00CC, 0x80C9, 0x00D8, 0x80DD, 0x80D7, 0x00D2, 0x00F0, 0x80F5, 0x80FF, 0x00FA,
    0x80EB, 0x00EE, 0x00E4, 0x80E1, 0x00A0, 0x80A5, 0x80AF, 0x00AA, 0x80BB, 0x00BE, 0x00B4,
    0x80B1, 0x8093, 0x0096, 0x009C, 0x8099, 0x0088, 0x808D, 0x8087, 0x0082, 0x8183, 0x0186,
    0x018C, 0x8189, 0x0198, 0x819D, 0x8197, 0x0192, 0x01B0, 0x81B5, 0x81BF, 0x01BA, 0x81AB,
    0x01AE, 0x01A4, 0x81A1, 0x01E0, 0x81E5, 0x81EF, 0x01EA, 0x81FB, 0x01FE, 0x01F4, 0x81F1,
    0x81D3, 0x01D6, 0x01DC, 0x81D9, 0x01C8, 0x81CD, 0x81C7, 0x01C2, 0x0140, 0x8145, 0x814F,
    0x014A, 0x815B, 0x015E, 0x0154, 0x8151, 0x8173, 0x0176, 0x017C, 0x8179, 0x0168, 0x816D,
    0x8167, 0x0162, 0x8123, 0x0126, 0x012C, 0x8129, 0x0138, 0x813D, 0x8137, 0x0132, 0x0110,
    0x8115, 0x811F, 0x011A, 0x810B, 0x010E, 0x0104, 0x8101, 0x8303, 0x0306, 0x030C, 0x8309,
    0x0318, 0x831D, 0x8317, 0x0312, 0x0330, 0x8335, 0x833F, 0x033A, 0x832B, 0x032E, 0x0324,
    0x8321, 0x0360, 0x8365, 0x836F, 0x036A, 0x837B, 0x037E, 0x0374, 0x8371, 0x8353, 0x0356,
    0x035C, 0x8359, 0x0348, 0x834D, 0x8347, 0x0342, 0x03C0, 0x83C5, 0x83CF, 0x03CA, 0x83DB,
    0x03DE, 0x03D4, 0x83D1, 0x83F3, 0x03F6, 0x03FC, 0x83F9, 0x03E8, 0x83ED, 0x83E7, 0x03E2,
    0x83A3, 0x03A6, 0x03AC, 0x83A9, 0x03B8, 0x83BD, 0x83B7, 0x03B2, 0x0390, 0x8395, 0x839F,
    0x039A, 0x838B, 0x038E, 0x0384, 0x8381, 0x0280, 0x8285, 0x828F, 0x028A, 0x829B, 0x029E,
    0x0294, 0x8291, 0x82B3, 0x02B6, 0x02BC, 0x82B9, 0x02A8, 0x82AD, 0x82A7, 0x02A2, 0x82E3,
    0x02E6, 0x02EC, 0x82E9, 0x02F8, 0x82FD, 0x82F7, 0x02F2, 0x02D0, 0x82D5, 0x82DF, 0x02DA,
    0x82CB, 0x02CE, 0x02C4, 0x82C1, 0x8243, 0x0246, 0x024C, 0x8249, 0x0258, 0x825D, 0x8257,
    0x0252, 0x0270, 0x8275, 0x827F, 0x027A, 0x826B, 0x026E, 0x0264, 0x8261, 0x0220, 0x8225,
    0x822F, 0x022A, 0x823B, 0x023E, 0x0234, 0x8231, 0x8213, 0x0216, 0x021C, 0x8219, 0x0208,
    0x820D, 0x8207, 0x0202};

uint16_t crc16(const uint8_t* data, uint16_t n) {
  uint16_t crc = 0;
  for (uint16_t i = 0; i < n; i++) {
#if defined(__AVR__)
    uint16_t entry = pgm_read_word(&kCrcTable[((crc >> 8) ^ data[i]) & 0xFF]);
#else
    uint16_t entry = kCrcTable[((crc >> 8) ^ data[i]) & 0xFF];
#endif
    crc = (uint16_t)(crc << 8) ^ entry;
  }
  return crc;
}

uint8_t sum_checksum(const uint8_t* data, uint16_t n) {  // Protocol 1.0 and Feetech: ~sum
  uint8_t sum = 0;
  for (uint16_t i = 0; i < n; i++) sum += data[i];
  return (uint8_t)~sum;
}

int16_t unzigzag(uint16_t z) { return (int16_t)((z >> 1) ^ (0 - (z & 1))); }

}  // namespace

const char* SkPlayer::load(const uint8_t* show, uint32_t length) {
  show_ = show;
  length_ = length;
  if (length < kHeaderBytes) return "the show is shorter than its header";
  for (uint8_t i = 0; i < 4; i++)
    if (u8(i) != kMagic[i]) return "not a spatialkey show (bad magic)";
  if (u8(4) != kVersion) return "the show is of another format version than this player";
  framing_ = u8(5);
  big_endian_ = u8(6);
  n_ = u8(7);
  if (framing_ != 1 && framing_ != 2) return "unknown framing";
  if (n_ == 0 || n_ > SK_MAX_SERVOS) return "more servos than SK_MAX_SERVOS";
  period_us_ = u32(8);
  baud_ = u32(12);
  stall_us_ = u32(16);
  on_exit_ = u8(20);
  on_stop_ = u8(21);
  on_fault_ = u8(22);
  on_torque_lost_ = u8(23);
  on_stall_ = u8(24);
  goal_size_ = u8(25);
  goal_addr_ = u16(26);
  present_addr_ = u16(28);
  present_size_ = u8(30);
  fb_length_ = u8(31);
  torque_addr_ = u16(32);
  fb_addr_ = u16(34);
  fb_torque_ = u8(36);
  fb_error_ = u8(37);
  error_mask_ = u8(38);
  cues_ = u16(40);
  takes_ = u16(42);
  idle_ = u16(44);
  if (goal_size_ != 2 && goal_size_ != 4) return "goal size is neither 2 nor 4 bytes";
  if (present_size_ != 2 && present_size_ != 4) return "present size is neither 2 nor 4 bytes";
  if (fb_length_ == 0 || fb_length_ > 16 || fb_torque_ >= fb_length_ ||
      (fb_error_ != 0xFF && fb_error_ >= fb_length_))
    return "bad feedback block";
  if (period_us_ < 1000) return "tick period below 1 ms";
  cue_table_ = kHeaderBytes + kServoBytes * n_;
  take_table_ = cue_table_ + kCueBytes * cues_;
  uint32_t take_bytes = 8 + 2u * n_;
  if (take_table_ + take_bytes * takes_ > length) return "the take table runs past the end";
  for (uint8_t i = 0; i < n_; i++) {
    uint32_t at = kHeaderBytes + kServoBytes * i;
    Servo& s = servo_[i];
    s.id = u8(at);
    s.low = u16(at + 2);
    s.high = u16(at + 4);
    s.step_q4 = u16(at + 6);
    s.tolerance = u16(at + 8);
    if (s.low > s.high || s.step_q4 == 0) return "a servo's limits or speed are empty";
  }
  for (uint16_t c = 0; c < cues_; c++)
    if (u16(cue_table_ + kCueBytes * c) >= takes_) return "a cue names a take not in the show";
  if (idle_ != 0xFFFF && idle_ >= takes_) return "the idle take is not in the show";
  for (uint16_t k = 0; k < takes_; k++) {
    uint32_t at = take_table_ + take_bytes * k;
    uint32_t ticks = u32(at + 4);
    // At most 4 nibbles a delta: the data must be there in full.
    if (ticks == 0 || u32(at) > length) return "a take is empty or starts past the end";
  }
  return nullptr;
}

void SkPlayer::say(const char* what, long a, long b) {
  char line[96];
  if (b >= 0)
    snprintf(line, sizeof line, "tick %lu: %s %ld %ld", (unsigned long)tick_, what, a, b);
  else if (a >= 0)
    snprintf(line, sizeof line, "tick %lu: %s %ld", (unsigned long)tick_, what, a);
  else
    snprintf(line, sizeof line, "tick %lu: %s", (unsigned long)tick_, what);
  SK_LOG(line);
}

bool SkPlayer::start(HardwareSerial& bus) {
  bus_ = &bus;
  bus.begin(baud_);
#ifdef SK_DIR_PIN
  pinMode(SK_DIR_PIN, OUTPUT);
  digitalWrite(SK_DIR_PIN, LOW);
#endif
  pinMode(SK_GO_PIN, INPUT_PULLUP);
  pinMode(SK_STOP_PIN, INPUT_PULLUP);
  uint16_t present[SK_MAX_SERVOS];
  for (uint8_t i = 0; i < n_; i++) {
    Servo& s = servo_[i];
    uint8_t data[4], error = 0;
    bool ok = false;
    for (uint8_t attempt = 0; attempt < kMisses && !ok; attempt++)
      ok = read(s.id, present_addr_, present_size_, data, &error);
    if (!ok) {
      snprintf(message_, sizeof message_, "servo id %u does not answer", s.id);
      mode_ = DONE;
      return false;
    }
    uint32_t p = big_endian_ ? ((uint32_t)data[0] << 8 | data[1])
                             : ((uint32_t)data[0] | (uint32_t)data[1] << 8);
    if (present_size_ == 4) p |= (uint32_t)data[2] << 16 | (uint32_t)data[3] << 24;
    if (p + s.tolerance < s.low || p > (uint32_t)s.high + s.tolerance) {
      snprintf(message_, sizeof message_, "servo id %u is at tick %lu, outside %u..%u",
               s.id, (unsigned long)p, s.low, s.high);
      mode_ = DONE;
      return false;
    }
    present[i] = (uint16_t)p;
    s.command = s.data = present[i];
    s.pos_q4 = (int32_t)present[i] << 4;
  }
  // Goal := present, then torque on: nothing moves until the ramp.
  sync_write(goal_addr_, goal_size_, present, -1);
  torque(1, -1);
  mode_ = HOLD;
  say("started, holding the present pose");
  wait_for_cue();
  next_us_ = micros();
  return true;
}

bool SkPlayer::button(uint8_t pin, bool& was_down) {
  bool down = digitalRead(pin) == LOW;
  bool pressed = down && !was_down;
  was_down = down;
  return pressed;
}

bool SkPlayer::step() {
  if (mode_ == DONE) return false;
  // The tick's time: sleep most of the wait, spin the last bit.
  for (;;) {
    int32_t wait = (int32_t)(next_us_ - micros());
    if (wait <= 0) break;
    if (wait > 300) delayMicroseconds(wait - 200);
  }
  uint32_t now = micros(), late = now - next_us_;
  // On the schedule, but a tick later than a tenth of a period moves the schedule: catching
  // up (the next step sooner than 0.9 periods after this one) would outrun the speed clamp
  // in real time. A late tick slows the take down by its lateness instead.
  next_us_ = late <= period_us_ / 10 ? next_us_ + period_us_ : now + period_us_;
  if (late > stall_us_) {
    say("tick late by us", (long)late);
    end(on_stall_, "stall: a tick was later than stall_timeout");
    return false;
  }
  if (button(SK_STOP_PIN, stop_down_)) {
    say("STOP");
    end(on_stop_, "STOP");
    return false;
  }
  if (button(SK_GO_PIN, go_down_)) {
    if (cue_ >= 0 && loops_left_ == 0) {
      say("GO: ends the looping cue", cue_);
      finish_cue();
    } else if (cue_ < 0 && next_cue_ < cues_) {
      start_cue(next_cue_);
    } else {
      say("GO ignored while a cue plays", cue_);
    }
  }
  if (mode_ == DONE) return false;
  if (cue_ < 0 && wait_until_ != 0 && tick_ >= wait_until_) start_cue(next_cue_);

  if (mode_ == PLAY) {
    if (++take_tick_ >= take_ticks_)
      take_ended();  // a loop or the idle take ramps again, a cue's end waits
    else
      for (uint8_t i = 0; i < n_; i++) {  // the data is each step's change
        Servo& s = servo_[i];
        s.step = (int16_t)(s.step + delta());
        s.data = (uint16_t)(s.data + s.step);
      }
  }
  if (mode_ == DONE) return false;
  if (mode_ == RAMP) ramp();
  send_goals();
  feedback();
  tick_++;
  return mode_ != DONE;
}

void SkPlayer::wait_for_cue() {
  cue_ = -1;
  if (next_cue_ >= cues_) {
    end(on_exit_, "the show is over");
    return;
  }
  uint32_t at = cue_table_ + kCueBytes * next_cue_;
  uint32_t wait_ms = u32(at + 4);
  wait_until_ = u8(at + 8) ? 0 : tick_ + 1 + (uint32_t)((uint64_t)wait_ms * 1000 / period_us_);
  if (idle_ != 0xFFFF)
    start_take(idle_);
  else
    mode_ = HOLD;
}

void SkPlayer::start_cue(uint16_t cue) {
  cue_ = cue;
  wait_until_ = 0;
  loops_left_ = u16(cue_table_ + kCueBytes * cue + 2);
  say("cue called", cue);
  start_take(u16(cue_table_ + kCueBytes * cue));
}

void SkPlayer::finish_cue() {
  next_cue_ = (uint16_t)(cue_ + 1);
  wait_for_cue();
}

void SkPlayer::start_take(uint16_t take) {
  uint32_t at = take_table_ + (8 + 2u * n_) * take;
  take_ = take;
  take_ticks_ = u32(at + 4);
  nib_ = 0;
  zeros_ = 0;
  for (uint8_t i = 0; i < n_; i++) {
    servo_[i].pos_q4 = (int32_t)servo_[i].command << 4;
    servo_[i].step = 0;
  }
  mode_ = RAMP;  // to the take's first pose, within the speeds (bumpless)
}

void SkPlayer::take_ended() {
  if (cue_ < 0 || loops_left_ == 0 || --loops_left_ > 0) {
    start_take(take_);  // the idle take loops until the next cue; a looping cue again
  } else {
    say("cue ends", cue_);
    finish_cue();
  }
}

void SkPlayer::ramp() {
  // Towards the take's first pose at each servo's speed; the tick that arrives sends it,
  // as the take's tick 0.
  bool arrived = true;
  uint32_t first = take_table_ + (8 + 2u * n_) * take_ + 8;
  for (uint8_t i = 0; i < n_; i++) {
    Servo& s = servo_[i];
    int32_t target = (int32_t)u16(first + 2 * i) << 4;
    int32_t d = target - s.pos_q4;
    if (d > (int32_t)s.step_q4) d = s.step_q4;
    if (d < -(int32_t)s.step_q4) d = -(int32_t)s.step_q4;
    s.pos_q4 += d;
    if (s.pos_q4 != target) arrived = false;
    s.data = (uint16_t)((s.pos_q4 + 8) >> 4);
  }
  if (arrived) {
    mode_ = PLAY;
    take_tick_ = 0;
    if (cue_ >= 0)
      say("cue starts", cue_);
    else
      say("idle starts", take_);
  }
}

uint8_t SkPlayer::nibble() {
  uint32_t at = u32(take_table_ + (8 + 2u * n_) * take_) + (nib_ >> 1);
  uint8_t byte = at < length_ ? u8(at) : 0;
  uint8_t v = (nib_ & 1) ? (byte & 0x0F) : (byte >> 4);
  nib_++;
  return v;
}

int16_t SkPlayer::delta() {
  if (zeros_) {
    zeros_--;
    return 0;
  }
  uint8_t z = nibble();
  if (z < 15) return unzigzag(z);
  uint8_t x = nibble();
  if (x < 15) {  // a run of x + 2 zero deltas, this one included
    zeros_ = x + 1u;
    return 0;
  }
  uint16_t wide = (uint16_t)(nibble() << 8);
  wide = (uint16_t)(wide | nibble() << 4);
  wide = (uint16_t)(wide | nibble());
  return unzigzag(wide);
}

void SkPlayer::send_goals() {
  // Defence in depth: the limits and the speed clamp again, whatever the data says.
  uint16_t goals[SK_MAX_SERVOS];
  for (uint8_t i = 0; i < n_; i++) {
    Servo& s = servo_[i];
    int32_t want = s.data;
    if (want < s.low) want = s.low;
    if (want > s.high) want = s.high;
    int32_t most = ((int32_t)s.step_q4 + 15) / 16 + 1;  // the clamp, and rounding to ticks
    if (want > (int32_t)s.command + most) want = s.command + most;
    if (want < (int32_t)s.command - most) want = s.command - most;
    s.command = (uint16_t)want;
    goals[i] = s.command;
  }
  sync_write(goal_addr_, goal_size_, goals, -1);
}

void SkPlayer::put_word(uint8_t* at, uint16_t value, uint8_t size) const {
  if (big_endian_) {
    at[0] = (uint8_t)(value >> 8);
    at[1] = (uint8_t)value;
  } else {
    at[0] = (uint8_t)value;
    at[1] = (uint8_t)(value >> 8);
  }
  for (uint8_t k = 2; k < size; k++) at[k] = 0;
}

void SkPlayer::sync_write(uint16_t address, uint8_t size, const uint16_t* values, int only) {
  uint8_t params[4 + SK_MAX_SERVOS * 5];
  uint16_t n = 0;
  params[n++] = (uint8_t)address;
  if (framing_ == 2) params[n++] = (uint8_t)(address >> 8);
  params[n++] = size;
  if (framing_ == 2) params[n++] = 0;
  for (uint8_t i = 0; i < n_; i++) {
    if (only >= 0 && i != only) continue;
    params[n++] = servo_[i].id;
    if (size == 1)
      params[n] = (uint8_t)values[i];
    else
      put_word(&params[n], values[i], size);
    n += size;
  }
  packet(kBroadcast, kSyncWrite, params, n);
}

void SkPlayer::torque(uint8_t on, int only) {
  uint16_t values[SK_MAX_SERVOS];
  for (uint8_t i = 0; i < n_; i++) values[i] = on;
  sync_write(torque_addr_, 1, values, only);
}

void SkPlayer::packet(uint8_t id, uint8_t instruction, const uint8_t* params, uint16_t n) {
  uint16_t len = 0;
  if (framing_ == 2) {
    // FF FF FD 00 | ID | LEN_L LEN_H | INST | params (FF FF FD stuffed with FD) | CRC
    const uint8_t head[] = {0xFF, 0xFF, 0xFD, 0x00, id, 0, 0, instruction};
    memcpy(packet_, head, sizeof head);
    len = sizeof head;
    for (uint16_t i = 0; i < n && len < SK_PACKET_BYTES - 3; i++) {
      packet_[len++] = params[i];
      if (len >= 3 && packet_[len - 3] == 0xFF && packet_[len - 2] == 0xFF &&
          packet_[len - 1] == 0xFD && len - 3 >= 8)
        packet_[len++] = 0xFD;
    }
    uint16_t body = (uint16_t)(len - 7 + 2);  // INST, params, CRC
    packet_[5] = (uint8_t)body;
    packet_[6] = (uint8_t)(body >> 8);
    uint16_t crc = crc16(packet_, len);
    packet_[len++] = (uint8_t)crc;
    packet_[len++] = (uint8_t)(crc >> 8);
  } else {
    // FF FF | ID | LEN | INST | params | ~sum
    packet_[0] = 0xFF;
    packet_[1] = 0xFF;
    packet_[2] = id;
    packet_[3] = (uint8_t)(n + 2);
    packet_[4] = instruction;
    memcpy(&packet_[5], params, n);
    len = (uint16_t)(5 + n);
    packet_[len] = sum_checksum(&packet_[2], (uint16_t)(len - 2));
    len++;
  }
  while (bus_->available() > 0) bus_->read();  // nothing stale is taken for a reply
#ifdef SK_DIR_PIN
  digitalWrite(SK_DIR_PIN, HIGH);
#endif
  bus_->write(packet_, len);
  bus_->flush();  // the last byte is out: the line can turn round
#ifdef SK_DIR_PIN
  digitalWrite(SK_DIR_PIN, LOW);
#endif
}

bool SkPlayer::read(uint8_t id, uint16_t address, uint8_t length, uint8_t* out, uint8_t* error) {
  uint8_t params[4] = {(uint8_t)address, (uint8_t)(address >> 8), length, 0};
  if (framing_ == 2)
    packet(id, kRead, params, 4);
  else {
    params[1] = length;
    packet(id, kRead, params, 2);
  }
  // The reply: 2.0 FF FF FD 00 ID LEN_L LEN_H 55 ERR data CRC; 1.0 FF FF ID LEN ERR data SUM.
  const uint16_t want = framing_ == 2 ? 11 + length : 6 + length;
  uint8_t* in = packet_;
  uint16_t got = 0;
  // Its bytes' time on the wire plus the servo's turnaround and the host's latency.
  uint32_t timeout = (uint32_t)((uint64_t)(want + 14) * 10 * 1000000 / baud_) + SK_REPLY_SLACK_US;
  uint32_t since = micros();
  while (got < want && (uint32_t)(micros() - since) < timeout) {
    int c = bus_->read();
    if (c < 0) continue;
    in[got++] = (uint8_t)c;
    // Resynchronise on the header: drop bytes before FF FF.
    if (got == 2 && !(in[0] == 0xFF && in[1] == 0xFF)) {
      in[0] = in[1];
      got = 1;
    }
  }
  if (got < want) return false;
  if (framing_ == 2) {
    if (in[2] != 0xFD || in[4] != id || in[7] != 0x55) return false;
    uint16_t crc = crc16(in, (uint16_t)(want - 2));
    if (in[want - 2] != (uint8_t)crc || in[want - 1] != (uint8_t)(crc >> 8)) return false;
    *error = in[8];
    memcpy(out, &in[9], length);
  } else {
    if (in[2] != id || in[3] != length + 2) return false;
    if (in[want - 1] != sum_checksum(&in[2], (uint16_t)(want - 3))) return false;
    *error = in[4];
    memcpy(out, &in[5], length);
  }
  return true;
}

void SkPlayer::feedback() {
  uint8_t i = read_turn_;
  read_turn_ = (uint8_t)((read_turn_ + 1) % n_);
  uint8_t data[16], error = 0;
  if (!read(servo_[i].id, fb_addr_, fb_length_, data, &error)) {
    if (++misses_[i] >= kMisses) fault(i, "stopped answering");
    return;
  }
  misses_[i] = 0;
  uint8_t hw = (fb_error_ == 0xFF ? error : data[fb_error_]) & error_mask_;
  if (hw) {
    say("hardware error: servo id, bits", servo_[i].id, hw);
    fault(i, "reported a hardware error");
  } else if (!data[fb_torque_]) {
    say("torque found off: servo id", servo_[i].id);
    snprintf(message_, sizeof message_, "servo id %u: torque found off (torque_lost)",
             servo_[i].id);
    end(on_torque_lost_, nullptr);
  }
}

void SkPlayer::fault(int servo, const char* what) {
  snprintf(message_, sizeof message_, "servo id %u %s (fault)", servo_[servo].id, what);
  torque(0, servo);  // the offending servo goes limp whatever the policy
  end(on_fault_, nullptr);
}

void SkPlayer::end(uint8_t action, const char* why) {
  if (why) snprintf(message_, sizeof message_, "%s", why);
  if (action == 1) torque(0, -1);
  say(action == 1 ? "end: torque off" : "end: holding");
  SK_LOG(message_);
  mode_ = DONE;
}
