// spatialkey show player: plays a show exported by `spatialkey export` on one servo bus.
//
// The show (docs/export.md) carries the servos, their limits and speed clamp, the
// protocol's registers, the torque policies, the cues and the delta-coded goal ticks.
// The player re-applies the limits and the speed clamp to every goal it sends, starts
// bumplessly (present positions read, then a ramp within the speeds), reads one servo's
// torque and hardware error each tick, and applies the policies on a fault, at the end
// and on STOP. Plain C++ on the Arduino API (HardwareSerial, micros, pins); on Linux the
// same file builds against a small shim (linux/arduino_shim.h).
#pragma once

#include <stddef.h>
#include <stdint.h>

#ifdef ARDUINO
#include <Arduino.h>
#else
#include "arduino_shim.h"
#endif

#include "sk_board.h"

#ifndef SK_MAX_SERVOS
#define SK_MAX_SERVOS 32
#endif
// The largest packet: a SYNC WRITE of 4-byte goals to every servo, stuffing included.
#define SK_PACKET_BYTES (16 + SK_MAX_SERVOS * 5 + 8)

#if defined(__AVR__)
#include <avr/pgmspace.h>
#define SK_BYTE(p) pgm_read_byte(p)
#else
#define SK_BYTE(p) (*(const uint8_t*)(p))
#endif

class SkPlayer {
 public:
  // Checks the show; nullptr if this build plays it, else the reason.
  const char* load(const uint8_t* show, uint32_t length);
  // Opens the bus, reads every servo's present position, holds it with torque on.
  // false (the reason in message()) when a servo is silent or outside its limits.
  bool start(HardwareSerial& bus);
  // One tick at its time (waits for it); false once the show is over (message() says why).
  bool step();
  const char* message() const { return message_; }
  uint32_t ticks() const { return tick_; }
  // Bytes of the player's static state (for the RAM estimate in the export's report).
  static size_t state_bytes() { return sizeof(SkPlayer); }

 private:
  enum Mode : uint8_t { HOLD, RAMP, PLAY, DONE };
  struct Servo {
    uint8_t id;
    uint16_t low, high, tolerance;
    uint16_t step_q4;    // the speed clamp: 1/16 ticks per tick
    int32_t pos_q4;      // where the ramp is, 1/16 ticks
    uint16_t command;    // the last goal sent
    uint16_t data;       // the take's decoded goal (before the player's own guard)
    int16_t step;        // the take's last step (goal minus the tick before's)
  };

  uint8_t u8(uint32_t at) const { return SK_BYTE(show_ + at); }
  // Unsigned arithmetic throughout: an AVR's int is 16 bits.
  uint16_t u16(uint32_t at) const { return (uint16_t)(u8(at) | (unsigned)u8(at + 1) << 8); }
  uint32_t u32(uint32_t at) const { return u16(at) | (uint32_t)u16(at + 2) << 16; }

  // Sequencing.
  void wait_for_cue();
  void start_cue(uint16_t cue);
  void finish_cue();
  void start_take(uint16_t take);
  void take_ended();
  void ramp();
  void end(uint8_t action, const char* why);
  // Decoding.
  int16_t delta();
  uint8_t nibble();
  // The wire.
  void send_goals();
  void sync_write(uint16_t address, uint8_t size, const uint16_t* values, int only);
  void torque(uint8_t on, int only);
  bool read(uint8_t id, uint16_t address, uint8_t length, uint8_t* out, uint8_t* error);
  void packet(uint8_t id, uint8_t instruction, const uint8_t* params, uint16_t n);
  void feedback();
  void fault(int servo, const char* what);
  void put_word(uint8_t* at, uint16_t value, uint8_t size) const;
  void say(const char* what, long a = -1, long b = -1);
  bool button(uint8_t pin, bool& was_down);

  const uint8_t* show_ = nullptr;
  uint32_t length_ = 0;
  HardwareSerial* bus_ = nullptr;
  // Header fields (docs/export.md).
  uint8_t framing_ = 0, big_endian_ = 0, n_ = 0, goal_size_ = 2, present_size_ = 2;
  uint8_t fb_length_ = 1, fb_torque_ = 0, fb_error_ = 0xFF, error_mask_ = 0;
  uint8_t on_exit_ = 0, on_stop_ = 0, on_fault_ = 0, on_torque_lost_ = 0, on_stall_ = 0;
  uint16_t goal_addr_ = 0, present_addr_ = 0, torque_addr_ = 0, fb_addr_ = 0;
  uint16_t cues_ = 0, takes_ = 0, idle_ = 0xFFFF;
  uint32_t period_us_ = 10000, baud_ = 1000000, stall_us_ = 250000;
  uint32_t cue_table_ = 0, take_table_ = 0;
  Servo servo_[SK_MAX_SERVOS];

  // State.
  Mode mode_ = DONE;
  uint16_t take_ = 0xFFFF;      // the take playing (or ramped to)
  uint32_t take_tick_ = 0, take_ticks_ = 0;
  uint32_t nib_ = 0, zeros_ = 0;  // decoder: nibble index from the take's data, zero run
  int32_t cue_ = -1;            // the cue playing, -1: none (idle or holding)
  uint16_t next_cue_ = 0;
  uint16_t loops_left_ = 0;     // 0: until GO
  uint32_t wait_until_ = 0;     // tick the next cue starts at without GO (0: waits for GO)
  uint32_t tick_ = 0, next_us_ = 0;
  uint8_t read_turn_ = 0, misses_[SK_MAX_SERVOS] = {0};
  bool go_down_ = false, stop_down_ = false;
  uint8_t packet_[SK_PACKET_BYTES];
  char message_[80] = "";
};
