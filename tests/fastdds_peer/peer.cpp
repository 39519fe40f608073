// A robot played by Fast DDS (eProsima, ROS 2's default middleware), for the interop test.
//
// It subscribes to geometry_msgs/Twist on rt/<ns>/cmd_vel, integrates a unicycle with the
// latest command (exact arc, zero-order hold) and publishes geometry_msgs/PoseStamped on
// rt/<ns>/pose at --rate Hz. All traffic stays on 127.0.0.1: the participant is built from
// the XML profile given by --profile (UDPv4 only, interface whitelist 127.0.0.1, unicast
// discovery, no multicast, no shared memory). At exit it prints one JSON line with what
// it received.
//
// usage: fastdds_peer --profile loopback.xml --domain D [--ns robot1] [--rate 50]
//                     [--duration 10] [--x 0] [--y 0] [--yaw 0]

#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <mutex>
#include <string>
#include <thread>

#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/publisher/DataWriter.hpp>
#include <fastdds/dds/publisher/Publisher.hpp>
#include <fastdds/dds/publisher/qos/DataWriterQos.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/DataReaderListener.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/subscriber/qos/DataReaderQos.hpp>
#include <fastdds/dds/topic/Topic.hpp>
#include <fastdds/dds/topic/TypeSupport.hpp>

#include "ros2_msgs.h"
#include "ros2_msgsPubSubTypes.h"

using namespace eprosima::fastdds::dds;
using geometry_msgs::msg::dds_::PoseStamped_;
using geometry_msgs::msg::dds_::PoseStamped_PubSubType;
using geometry_msgs::msg::dds_::Twist_;
using geometry_msgs::msg::dds_::Twist_PubSubType;

static std::atomic<bool> g_stop{false};
static void on_signal(int) { g_stop = true; }

struct Received {
    std::mutex m;
    long count = 0, nonzero = 0, nonfinite = 0;
    double v = 0.0, w = 0.0, max_v = 0.0, max_w = 0.0;
    double first_t = -1.0;
};

class CmdListener : public DataReaderListener {
public:
    CmdListener(Received& r, std::chrono::steady_clock::time_point t0) : rec_(r), t0_(t0) {}
    void on_data_available(DataReader* reader) override {
        Twist_ msg;
        SampleInfo info;
        while (reader->take_next_sample(&msg, &info) == ReturnCode_t::RETCODE_OK) {
            if (!info.valid_data) continue;
            std::lock_guard<std::mutex> lock(rec_.m);
            const double v = msg.linear().x(), w = msg.angular().z();
            rec_.count++;
            if (!std::isfinite(v) || !std::isfinite(w)) { rec_.nonfinite++; continue; }
            if (v != 0.0 || w != 0.0) rec_.nonzero++;
            if (rec_.first_t < 0)
                rec_.first_t = std::chrono::duration<double>(
                    std::chrono::steady_clock::now() - t0_).count();
            rec_.v = v;
            rec_.w = w;
            rec_.max_v = std::max(rec_.max_v, std::fabs(v));
            rec_.max_w = std::max(rec_.max_w, std::fabs(w));
        }
    }
private:
    Received& rec_;
    std::chrono::steady_clock::time_point t0_;
};

static const char* arg(int argc, char** argv, const char* name, const char* dflt) {
    for (int i = 1; i + 1 < argc; ++i)
        if (std::string(argv[i]) == name) return argv[i + 1];
    return dflt;
}

int main(int argc, char** argv) {
    const std::string profile = arg(argc, argv, "--profile", "");
    const int domain = std::atoi(arg(argc, argv, "--domain", "0"));
    const std::string ns = arg(argc, argv, "--ns", "robot1");
    const double rate = std::atof(arg(argc, argv, "--rate", "50"));
    const double duration = std::atof(arg(argc, argv, "--duration", "10"));
    double x = std::atof(arg(argc, argv, "--x", "0"));
    double y = std::atof(arg(argc, argv, "--y", "0"));
    double q = std::atof(arg(argc, argv, "--yaw", "0"));
    if (profile.empty()) { std::fprintf(stderr, "--profile is required\n"); return 2; }
    std::signal(SIGTERM, on_signal);
    std::signal(SIGINT, on_signal);

    auto* factory = DomainParticipantFactory::get_instance();
    if (factory->load_XML_profiles_file(profile) != ReturnCode_t::RETCODE_OK) {
        std::fprintf(stderr, "cannot load %s\n", profile.c_str());
        return 2;
    }
    DomainParticipant* p = factory->create_participant_with_profile(domain, "loopback_only");
    if (!p) { std::fprintf(stderr, "cannot create the participant\n"); return 2; }
    TypeSupport twist_type(new Twist_PubSubType());
    TypeSupport pose_type(new PoseStamped_PubSubType());
    twist_type.register_type(p);
    pose_type.register_type(p);
    Topic* cmd_topic = p->create_topic("rt/" + ns + "/cmd_vel", twist_type.get_type_name(),
                                       TOPIC_QOS_DEFAULT);
    Topic* pose_topic = p->create_topic("rt/" + ns + "/pose", pose_type.get_type_name(),
                                        TOPIC_QOS_DEFAULT);
    const auto t0 = std::chrono::steady_clock::now();
    Received rec;
    CmdListener listener(rec, t0);
    Subscriber* sub = p->create_subscriber(SUBSCRIBER_QOS_DEFAULT);
    DataReaderQos rq = DATAREADER_QOS_DEFAULT;  // ROS 2 default: reliable, volatile, last 10
    rq.reliability().kind = RELIABLE_RELIABILITY_QOS;
    rq.durability().kind = VOLATILE_DURABILITY_QOS;
    rq.history().kind = KEEP_LAST_HISTORY_QOS;
    rq.history().depth = 10;
    DataReader* reader = sub->create_datareader(cmd_topic, rq, &listener);
    Publisher* pub = p->create_publisher(PUBLISHER_QOS_DEFAULT);
    DataWriterQos wq = DATAWRITER_QOS_DEFAULT;  // sensor data: best effort, last 5
    wq.reliability().kind = BEST_EFFORT_RELIABILITY_QOS;
    wq.durability().kind = VOLATILE_DURABILITY_QOS;
    wq.history().kind = KEEP_LAST_HISTORY_QOS;
    wq.history().depth = 5;
    DataWriter* writer = pub->create_datawriter(pose_topic, wq);
    if (!reader || !writer) { std::fprintf(stderr, "cannot create the endpoints\n"); return 2; }
    std::printf("{\"ready\": true, \"cmd_type\": \"%s\", \"pose_type\": \"%s\"}\n",
                twist_type.get_type_name().c_str(), pose_type.get_type_name().c_str());
    std::fflush(stdout);

    const double dt = 1.0 / rate;
    long published = 0;
    auto next = t0;
    while (!g_stop) {
        const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
                             .count();
        if (t >= duration) break;
        PoseStamped_ ps;
        const auto wall = std::chrono::system_clock::now().time_since_epoch();
        const long long ns_wall = std::chrono::duration_cast<std::chrono::nanoseconds>(wall)
                                      .count();
        ps.header().stamp().sec(static_cast<int32_t>(ns_wall / 1000000000LL));
        ps.header().stamp().nanosec(static_cast<uint32_t>(ns_wall % 1000000000LL));
        ps.header().frame_id("world");
        ps.pose().position().x(x);
        ps.pose().position().y(y);
        ps.pose().orientation().z(std::sin(0.5 * q));
        ps.pose().orientation().w(std::cos(0.5 * q));
        writer->write(&ps);
        ++published;
        double v, w;
        {
            std::lock_guard<std::mutex> lock(rec.m);
            v = rec.v;
            w = rec.w;
        }
        const double half = 0.5 * w * dt;
        const double s = std::fabs(half) < 1e-6 ? v * dt : v * dt * std::sin(half) / half;
        x += s * std::cos(q + half);
        y += s * std::sin(q + half);
        q = std::remainder(q + w * dt, 2.0 * M_PI);
        next += std::chrono::duration_cast<std::chrono::steady_clock::duration>(
            std::chrono::duration<double>(dt));
        std::this_thread::sleep_until(next);
    }
    // keep listening briefly: the bridge's zero commands at shutdown must be seen
    const auto until = std::chrono::steady_clock::now() + std::chrono::milliseconds(
        g_stop ? 0 : 300);
    while (std::chrono::steady_clock::now() < until)
        std::this_thread::sleep_for(std::chrono::milliseconds(10));
    {
        std::lock_guard<std::mutex> lock(rec.m);
        std::printf("{\"received\": %ld, \"nonzero\": %ld, \"nonfinite\": %ld, \"last_v\": %.17g, "
                    "\"last_w\": %.17g, \"max_abs_v\": %.17g, \"max_abs_w\": %.17g, "
                    "\"first_twist_s\": %.6f, \"published\": %ld, \"x\": %.17g, \"y\": %.17g, "
                    "\"yaw\": %.17g}\n", rec.count, rec.nonzero, rec.nonfinite, rec.v, rec.w,
                    rec.max_v, rec.max_w, rec.first_t, published, x, y, q);
        std::fflush(stdout);
    }
    reader->set_listener(nullptr);
    p->delete_contained_entities();
    factory->delete_participant(p);
    return 0;
}
