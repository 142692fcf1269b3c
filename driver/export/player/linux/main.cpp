// The player on Linux: player_linux PORT SHOW.bin [TRACE]. Exit status 0 when the show
// ends or is stopped, 1 when the show is refused, 2 on a fault, 3 when PORT cannot open.
// "--state-bytes" prints the player's static state size (the RAM estimate) and exits.
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <vector>

#include "sk_player.h"

int main(int argc, char** argv) {
  if (argc == 2 && strcmp(argv[1], "--state-bytes") == 0) {
    printf("%zu\n", SkPlayer::state_bytes());
    return 0;
  }
  if (argc < 3) {
    fprintf(stderr, "usage: player_linux PORT SHOW.bin [TRACE]\n");
    return 1;
  }
  FILE* f = fopen(argv[2], "rb");
  if (!f) {
    fprintf(stderr, "player: cannot read %s\n", argv[2]);
    return 1;
  }
  std::vector<uint8_t> show;
  uint8_t chunk[4096];
  size_t k;
  while ((k = fread(chunk, 1, sizeof chunk, f)) > 0) show.insert(show.end(), chunk, chunk + k);
  fclose(f);
  // A board's player has its CPU to itself; here it asks for real-time scheduling (as the
  // simulator does), and says so when it may not have it.
  sched_param rt = {};
  rt.sched_priority = 10;
  if (sched_setscheduler(0, SCHED_RR, &rt) != 0)
    fprintf(stderr, "player: no real-time scheduling here; ticks may be late on a busy host\n");
  shim_setup(SK_GO_PIN, SK_STOP_PIN, argc > 3 ? argv[3] : nullptr);
  static SkPlayer player;
  const char* refused = player.load(show.data(), (uint32_t)show.size());
  if (refused) {
    fprintf(stderr, "player: %s: %s\n", argv[2], refused);
    return 1;
  }
  HardwareSerial bus(argv[1]);
  if (!player.start(bus)) {
    fprintf(stderr, "player: %s\n", player.message());
    return 2;
  }
  while (player.step()) {
  }
  const char* why = player.message();
  fprintf(stderr, "player: %s\n", why);
  return strstr(why, "(fault)") || strstr(why, "(torque_lost)") || strstr(why, "stall") ? 2 : 0;
}
