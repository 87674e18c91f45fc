add_executable(rigloc-client main.cc session_replay.cc)
target_link_libraries(rigloc-client PRIVATE rigloc::api rigloc::eval rigloc::features rigloc::map)
