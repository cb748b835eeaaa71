// A user's program: links the installed library, writes and reads a map file.
#include <changedet/core.hpp>

#include <iostream>

int main(int argc, char** argv) {
  if (argc != 2) return 2;
  changedet::MapFileWriter w;
  w.add_section("consumer.hello", {1, 2, 3, 4});
  w.write(argv[1]);
  changedet::MapFileReader r(argv[1]);
  const bool ok = r.read("consumer.hello").size() == 4;
  std::cout << "changedet " << changedet::version() << (ok ? " ok" : " FAILED") << "\n";
  return ok ? 0 : 1;
}
