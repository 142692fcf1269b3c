#include "arduino_shim.h"

#include <asm/termbits.h>
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/ioctl.h>
#include <time.h>
#include <unistd.h>

namespace {

volatile sig_atomic_t go_presses = 0, stop_presses = 0;
uint8_t go_pin_ = 255, stop_pin_ = 255;
int go_held = 0, stop_held = 0;  // reads the pin stays down for, once pressed
FILE* trace = nullptr;

void on_go(int) { go_presses = go_presses + 1; }
void on_stop(int) { stop_presses = stop_presses + 1; }

uint64_t now_ns() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

}  // namespace

uint32_t micros() { return (uint32_t)(now_ns() / 1000); }
uint32_t millis() { return (uint32_t)(now_ns() / 1000000); }

void delayMicroseconds(uint32_t us) {
  timespec ts = {(time_t)(us / 1000000), (long)(us % 1000000) * 1000};
  while (nanosleep(&ts, &ts) != 0 && errno == EINTR) {
  }
}

void delay(uint32_t ms) { delayMicroseconds(ms * 1000); }
void pinMode(uint8_t, uint8_t) {}
void digitalWrite(uint8_t, uint8_t) {}

int digitalRead(uint8_t pin) {
  // A signal presses the pin for two reads (the player reads each pin once a tick).
  if (pin == go_pin_) {
    if (go_held == 0 && go_presses > 0) {
      go_presses = go_presses - 1;
      go_held = 2;
    }
    if (go_held > 0) return go_held-- > 0 ? LOW : HIGH;
  } else if (pin == stop_pin_) {
    if (stop_held == 0 && stop_presses > 0) {
      stop_presses = stop_presses - 1;
      stop_held = 2;
    }
    if (stop_held > 0) return stop_held-- > 0 ? LOW : HIGH;
  }
  return HIGH;
}

void HardwareSerial::begin(uint32_t baud) {
  fd_ = open(path_, O_RDWR | O_NOCTTY | O_NONBLOCK);
  if (fd_ < 0) {
    fprintf(stderr, "player: cannot open %s\n", path_);
    exit(3);
  }
  // Raw 8N1 at any rate (termios2: what pyserial sets; the simulator reads it back).
  struct termios2 tio;
  ioctl(fd_, TCGETS2, &tio);
  tio.c_iflag = 0;
  tio.c_oflag = 0;
  tio.c_lflag = 0;
  tio.c_cflag = CS8 | CREAD | CLOCAL | BOTHER;
  tio.c_ispeed = tio.c_ospeed = baud;
  tio.c_cc[VMIN] = 0;
  tio.c_cc[VTIME] = 0;
  ioctl(fd_, TCSETS2, &tio);
}

size_t HardwareSerial::write(const uint8_t* data, size_t n) {
  if (trace) {
    fprintf(trace, "W %lu ", (unsigned long)micros());
    for (size_t i = 0; i < n; i++) fprintf(trace, "%02x", data[i]);
    fputc('\n', trace);
  }
  size_t done = 0;
  while (done < n) {
    ssize_t k = ::write(fd_, data + done, n - done);
    if (k > 0)
      done += (size_t)k;
    else if (k < 0 && errno != EAGAIN && errno != EINTR)
      break;
  }
  return done;
}

int HardwareSerial::available() {
  int n = 0;
  return ioctl(fd_, FIONREAD, &n) == 0 ? n : 0;
}

int HardwareSerial::read() {
  // A board's UART read returns at once; here an empty port waits up to 200 us for a
  // byte, so a player polling for a reply lets the simulator run.
  uint8_t c;
  if (::read(fd_, &c, 1) == 1) return c;
  pollfd p = {fd_, POLLIN, 0};
  timespec wait = {0, 200000};
  if (ppoll(&p, 1, &wait, nullptr) == 1 && ::read(fd_, &c, 1) == 1) return c;
  return -1;
}

void HardwareSerial::flush() {}  // a pty has no transmitter to drain

void shim_setup(uint8_t go_pin, uint8_t stop_pin, const char* trace_path) {
  go_pin_ = go_pin;
  stop_pin_ = stop_pin;
  signal(SIGUSR1, on_go);
  signal(SIGUSR2, on_stop);
  signal(SIGTERM, on_stop);
  signal(SIGINT, on_stop);
  if (trace_path) trace = fopen(trace_path, "w");
}

void shim_log(const char* line) {
  fprintf(stderr, "E %lu %s\n", (unsigned long)micros(), line);
  if (trace) {
    fprintf(trace, "E %lu %s\n", (unsigned long)micros(), line);
    fflush(trace);
  }
}
