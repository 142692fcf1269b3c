// The Arduino calls the player core uses, on Linux: micros/millis/delayMicroseconds on
// the monotonic clock, HardwareSerial on a tty (a simulator's pty), and the GO and STOP
// pins pressed by signals (SIGUSR1: GO, SIGUSR2 / SIGTERM / SIGINT: STOP). With a trace
// file open, every write is logged as "W <micros> <hex bytes>" (what went on the wire).
#pragma once

#include <stddef.h>
#include <stdint.h>

#define PROGMEM
#define LOW 0
#define HIGH 1
#define INPUT 0
#define OUTPUT 1
#define INPUT_PULLUP 2

uint32_t micros();
uint32_t millis();
void delayMicroseconds(uint32_t us);
void delay(uint32_t ms);
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t value);
int digitalRead(uint8_t pin);

class HardwareSerial {
 public:
  explicit HardwareSerial(const char* path) : path_(path) {}
  void begin(uint32_t baud);
  size_t write(const uint8_t* data, size_t n);
  int available();
  int read();
  void flush();
  bool ok() const { return fd_ >= 0; }

 private:
  const char* path_;
  int fd_ = -1;
};

// Linux only: the pins the signals press, the trace file, and the log line.
void shim_setup(uint8_t go_pin, uint8_t stop_pin, const char* trace_path);
void shim_log(const char* line);
